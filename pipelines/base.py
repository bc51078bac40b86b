"""A pipeline is a config model and a list of stages run in order over one dataset of streams."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Protocol

from pydantic import BaseModel

from calibgraph.dataset import Dataset

log = logging.getLogger("calibgraph")


@dataclass
class ReportSection:
    title: str
    html: str = ""
    images: list[tuple[str, str]] = field(default_factory=list)  # (file name, caption)


@dataclass
class Context:
    """What the stages share: the validated config, the dataset, the results so far, the output."""

    config: BaseModel
    config_source: Path
    dataset: Dataset
    out: Path  # the (temporary) output folder being written
    results: dict[str, Any] = field(default_factory=dict)
    report: list[ReportSection] = field(default_factory=list)
    reference: dict | None = None  # an earlier calibration to compare with (--reference)
    priors: dict[str, Path] = field(default_factory=dict)  # --prior NAME=PATH: earlier results to start from


class Stage(Protocol):
    name: str

    def run(self, ctx: Context) -> None: ...


@dataclass(frozen=True)
class Pipeline:
    name: str
    description: str
    config_model: type[BaseModel]
    stages: tuple[Stage, ...]
    sensors: tuple[str, ...]  # what --input names SENSOR=PATH can give
    summary: Callable[[Context], str]  # the text `calibgraph run` prints when done: tables of results
    table_sensor: str | None = None  # a one-sensor table given without SENSOR= is this sensor's
    reference_sections: tuple[str, ...] = ()  # the calibration.yaml sections --reference compares with

    def run(self, ctx: Context) -> None:
        for i, stage in enumerate(self.stages, start=1):
            log.info("[%d/%d] %s", i, len(self.stages), stage.name)
            start = time.perf_counter()
            stage.run(ctx)
            log.debug("  %s took %.3f s", stage.name, time.perf_counter() - start)
