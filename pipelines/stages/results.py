"""Writing results: ``calibration.yaml`` with what every result file says, and text tables."""

from __future__ import annotations

import datetime as _dt

import numpy as np

import calibgraph
from calibgraph.config import dump
from calibgraph.output import dump_yaml
from calibgraph.pipelines.base import Context


def vec(a) -> list:
    return [float(v) for v in np.asarray(a).ravel()]


def mat(a) -> list:
    return [vec(row) for row in np.asarray(a)]


def triad_yaml(result, names, sigma_T, units: dict) -> dict:
    """T, K, b, their sigmas, the misalignment terms and the covariance of a calibrated triad."""
    s = result.sigma
    m = len(names) - 6
    return {
        "T": mat(result.T),
        "K": vec(result.K),
        "b": vec(result.b),
        "sigma": {"T": mat(sigma_T), "K": vec(s[m : m + 3]), "b": vec(s[m + 3 :])},
        "misalignment": {n: float(v) for n, v in zip(names[:m], result.theta[:m])},
        "covariance": {"order": list(names), "matrix": mat(result.cov)},
        "units": units,
    }


def write_calibration(ctx: Context, model_text: str, frames: str, sections: dict) -> dict:
    """Write ``calibration.yaml``: version, time, the model in words, frames, the pipeline's
    ``sections``, inputs with their sha256, streams, notes and the full config."""
    data = {
        "calibgraph": calibgraph.__version__,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "model": model_text,
        "frames": frames,
        **sections,
        "inputs": [{"path": str(f.path), "sha256": f.sha256, "format": f.format} for f in ctx.dataset.inputs],
        "streams": [s.describe() for s in ctx.dataset.streams],
        "notes": list(ctx.dataset.notes),
        "config": {"source": str(ctx.config_source), **dump(ctx.config)},
    }
    (ctx.out / "calibration.yaml").write_text("# calibgraph result. " + model_text + "\n" + dump_yaml(data),
                                              encoding="utf-8")
    ctx.results["calibration"] = data
    return data


def text_table(title: str, rows, reference: bool) -> list[str]:
    """Lines of a plain-text table of (name, value, 1-sigma[, reference]) rows."""
    header = (title, "value", "1-sigma") + (("reference",) if reference else ())
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]
    lines = ["  ".join(h.ljust(w) for h, w in zip(header, widths)).rstrip()]
    lines += ["  ".join(str(c).ljust(w) for c, w in zip(row[: len(header)], widths)).rstrip() for row in rows]
    return lines
