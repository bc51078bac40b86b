"""The factor registry: built-in factors and plugins, found through one entry-point group.

A plugin package declares, in its ``pyproject.toml``::

    [project.entry-points."calibgraph.factors"]
    "myplugin.my_factor" = "myplugin.factors:MyFactor"

where ``MyFactor`` subclasses :class:`Factor`. calibgraph's own factors are declared the same way,
so ``calibgraph factors`` and configs treat both alike (see docs/writing-a-factor.md).
"""

from __future__ import annotations

import inspect
import warnings
from abc import ABC, abstractmethod
from dataclasses import dataclass
from functools import lru_cache
from importlib.metadata import entry_points
from typing import Any, ClassVar, Mapping

import gtsam
import numpy as np

from calibgraph.errors import ConfigError

ENTRY_POINT_GROUP = "calibgraph.factors"


@dataclass(frozen=True)
class Variable:
    """A variable a factor connects: its role in the factor, its type, and what it means."""

    role: str
    kind: str  # "Vector9", "Pose3", ...
    doc: str


@dataclass(frozen=True)
class Binding:
    """A graph variable given to a factor: its key, the names of its components, its start value.

    A stage may solve for a rescaled variable (for example the calibration of a reading first
    mapped to SI units); component i's physical value, in the units the results file reports, is
    ``offset[i] + scale[i] * state[i]``. A factor that speaks of physical values uses that map.
    """

    key: int
    names: tuple[str, ...]
    value: np.ndarray
    scale: np.ndarray | None = None  # None: ones
    offset: np.ndarray | None = None  # None: zeros

    @classmethod
    def free_part(cls, key: int, names, value, mask, scale=None, offset=None) -> "Binding":
        """The binding of a variable that holds the ``mask``-selected components of a full
        parameter vector (``names``, ``value``, and the physical map ``scale``, ``offset``)."""
        mask = np.asarray(mask, bool)
        pick = lambda a: None if a is None else np.asarray(a, float)[mask]  # noqa: E731
        return cls(key, tuple(np.array(names)[mask]), np.asarray(value, float)[mask], pick(scale), pick(offset))

    def affine(self) -> tuple[np.ndarray, np.ndarray]:
        n = len(self.names)
        scale = np.ones(n) if self.scale is None else np.asarray(self.scale, float)
        offset = np.zeros(n) if self.offset is None else np.asarray(self.offset, float)
        return scale, offset


class Factor(ABC):
    """Base of every calibgraph factor.

    Subclasses set ``name`` and ``variables``, write the measurement model in the class
    docstring, and implement :meth:`gtsam_factor` and :meth:`from_config`.
    """

    name: ClassVar[str]
    variables: ClassVar[tuple[Variable, ...]]

    @abstractmethod
    def gtsam_factor(self) -> gtsam.NonlinearFactor:
        """The factor to add to a ``gtsam.NonlinearFactorGraph``."""

    @classmethod
    @abstractmethod
    def from_config(cls, bindings: Mapping[str, Binding], params: Mapping[str, Any]) -> "Factor":
        """Build from a config entry: ``bindings`` maps each variable role to a graph variable."""

    @classmethod
    def model(cls) -> str:
        """The measurement model: the class docstring, as written."""
        return inspect.cleandoc(cls.__doc__ or "(no model documented)")

    @classmethod
    def summary(cls) -> str:
        return cls.model().split("\n\n")[0].replace("\n", " ")


@lru_cache(maxsize=1)
def available_factors() -> dict[str, type[Factor]]:
    """Every registered factor by name. A plugin that fails to load is skipped with a warning."""
    found: dict[str, type[Factor]] = {}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        try:
            cls = ep.load()
        except Exception as exc:  # a broken plugin must not break calibgraph
            warnings.warn(f"factor plugin '{ep.name}' ({ep.value}) failed to load: {exc}", stacklevel=2)
            continue
        if not (inspect.isclass(cls) and issubclass(cls, Factor)):
            warnings.warn(f"factor plugin '{ep.name}' ({ep.value}) is not a calibgraph Factor", stacklevel=2)
            continue
        if getattr(cls, "name", ep.name) != ep.name:
            warnings.warn(f"factor plugin '{ep.name}' declares name '{cls.name}'; using '{ep.name}'", stacklevel=2)
        found[ep.name] = cls
    return dict(sorted(found.items()))


def get_factor(name: str) -> type[Factor]:
    factors = available_factors()
    if name not in factors:
        raise ConfigError(
            f"factor '{name}' is not registered; available: {', '.join(factors) or 'none'} "
            f"(plugins register through the '{ENTRY_POINT_GROUP}' entry-point group)"
        )
    return factors[name]
