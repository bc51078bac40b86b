"""Shared test helpers: numerical derivatives, simulated sessions, the packaged paths."""

from __future__ import annotations

from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parent / "data"
ROOT = Path(__file__).resolve().parent.parent
XSENS_ACC = DATA / "xsens" / "xsens_acc.mat.gz"
XSENS_GYRO = DATA / "xsens" / "xsens_gyro.mat.gz"
XSENS_FACTORY = DATA / "xsens" / "factory_calibration.yaml"
XSENS_GRAVITY = 9.81744


def numerical_jacobian(f, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central differences of f: R^n -> R^m, step scaled to each component."""
    x = np.asarray(x, float)
    cols = []
    for i in range(len(x)):
        step = h * max(1.0, abs(x[i]))
        xp, xm = x.copy(), x.copy()
        xp[i] += step
        xm[i] -= step
        cols.append((f(xp) - f(xm)) / (2.0 * step))
    return np.column_stack(cols)


def damage(data: bytes, rng, op: int) -> bytes:
    """``data`` damaged one of four ways (``op`` 0-3): bytes flipped, cut off, deleted, inserted."""
    data = bytearray(data)
    at = rng.randrange(len(data))
    if op == 0:
        for _ in range(rng.randint(1, 8)):
            data[rng.randrange(len(data))] = rng.randrange(256)
    elif op == 1:
        data = data[:at]
    elif op == 2:
        del data[at : at + rng.randint(1, 200)]
    else:
        data[at:at] = rng.randbytes(rng.randint(1, 50))
    return bytes(data)


# `calibgraph simulate flight` switches that leave the aiding sensors out: an IMU + GPS flight
NO_AIDING = [f"{name}.enabled=false" for name in ("baro", "range", "laser", "mag")]


SVG_NS = "{http://www.w3.org/2000/svg}"


def check_report_svgs(out: Path, expected: dict[str, tuple[str, ...]]) -> None:
    """The report's plots: exactly the expected SVGs (no PNG), each XML with an <svg> root of a
    positive size, inline in report.html (the file's markup itself), holding its axis labels,
    title and legend text; no line drawn with more points than two per pixel column."""
    import re
    import xml.etree.ElementTree as ET

    page = (out / "report.html").read_text(encoding="utf-8")
    assert {p.name for p in out.glob("*.svg")} == set(expected) and not list(out.glob("*.png"))
    assert page.count("<svg ") == len(expected) and "<img" not in page
    for name, labels in expected.items():
        markup = (out / name).read_text(encoding="utf-8")
        root = ET.fromstring(markup)
        assert root.tag == SVG_NS + "svg", (name, root.tag)
        width, height = float(root.get("width")), float(root.get("height"))
        assert 600 <= width <= 2000 and 300 <= height <= 1500, (name, width, height)
        assert markup in page, name
        texts = set()
        for element in root.iter(SVG_NS + "text"):
            lines = ["".join(span.itertext()) for span in element.iter(SVG_NS + "tspan")]
            texts.update(lines)
            texts.add(" ".join(lines))
        for label in labels:
            assert any(label in t for t in texts), (name, label)
        for d in re.findall(r"<path d='(M[^']*)' stroke='#[0-9a-f]+' stroke-width", markup):
            assert d.count(",") <= 2 * width + 50, (name, d.count(","))


def check_no_plots(out: Path) -> None:
    """``report.plots=false``: the results, but no plot file and no report.html."""
    assert (out / "calibration.yaml").is_file()
    assert not list(out.glob("*.svg")) and not list(out.glob("*.png")) and not (out / "report.html").exists()
