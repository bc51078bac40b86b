"""Shared test helpers: numerical derivatives, simulated sessions, the packaged paths, the reports' SVG checks."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Mapping, Sequence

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
UNIT = re.compile(r"\[[^\]]+\]")  # a unit in an axis label: "time [s] from t = ...", "north [m]"


def svg_texts(path: Path) -> tuple[tuple[int, int], str]:
    """Width and height of an SVG file, after checking it parses as XML with an <svg> root, and
    all its text (each <text>'s lines joined by newlines, one <text> a line)."""
    import xml.etree.ElementTree as ET

    root = ET.fromstring(path.read_text(encoding="utf-8"))
    assert root.tag == f"{SVG_NS}svg", (path.name, root.tag)
    width, height = int(root.get("width")), int(root.get("height"))
    assert width > 0 and height > 0, (path.name, width, height)
    texts = ["\n".join(span.text or "" for span in text.iter(f"{SVG_NS}tspan")) for text in root.iter(f"{SVG_NS}text")]
    return (width, height), "\n".join(texts)


def check_svg_files(out: Path, expected: Mapping[str, Sequence[str]], max_bytes: int) -> None:
    """Every expected SVG written (2 kB to ``max_bytes``), well-formed, of a sensible size, holding
    its text (``expected[name]``: axis labels, legend entries, titles), and inline in report.html
    (the file's markup itself); no other SVG, no PNG, no <img>."""
    page = (out / "report.html").read_text(encoding="utf-8")
    assert page.count("<svg ") == len(expected) and "<img" not in page and not list(out.glob("*.png"))
    assert {p.name for p in out.glob("*.svg")} == set(expected)
    for name, labels in expected.items():
        path = out / name
        assert 2_000 < path.stat().st_size < max_bytes, (name, path.stat().st_size)
        (width, height), text = svg_texts(path)
        assert 600 <= width <= 2000 and 300 <= height <= 1500, (name, width, height)
        assert path.read_text(encoding="utf-8") in page, name
        for label in labels:
            assert label in text, (name, label)


def overlaps(a, b) -> bool:
    """Whether two boxes (left, top, width, height) overlap."""
    return a[0] < b[0] + b[2] and b[0] < a[0] + a[2] and a[1] < b[1] + b[3] and b[1] < a[1] + a[3]


def check_figure(name: str, fig) -> None:
    """An :class:`calibgraph.svgplot.Figure`: units on every axis label drawn (a frameless axes'
    in its one label; an x axis without tick labels, above another on the same time scale, has
    none); each legend right of its axes, clear of every axes and every other legend, inside the
    figure; no line drawn with more points than two per pixel column."""
    legends = []
    for ax in fig.axes:
        if ax.frame:
            assert UNIT.search(ax.ylabel), (name, ax.title, ax.ylabel)
        if ax.show_xticks:
            assert UNIT.search(ax.xlabel), (name, ax.title, ax.xlabel)
        else:
            assert not ax.xlabel and ax.x.shared, (name, ax.xlabel)
        if ax.legend:
            box = ax.legend_box()
            assert ax.legend_entries() and box[0] >= ax.box[0] + ax.box[2], (name, box)
            assert box[0] + box[2] <= fig.width and box[1] + box[3] <= fig.height, (name, box, fig.width)
            assert not any(overlaps(box, other.box) for other in fig.axes), (name, box)
            legends.append(box)
    assert legends, name
    for i, a in enumerate(legends):
        for b in legends[i + 1:]:
            assert not overlaps(a, b), (name, a, b)
    for d in re.findall(r"<path d='(M[^']*)' stroke='#[0-9a-f]+' stroke-width", fig.svg()):
        assert d.count(",") <= 2 * fig.width + 50, (name, d.count(","))


def check_no_matplotlib(run_call: str, cwd: Path, drawn: Path) -> None:
    """``run_call`` (a ``run(...)`` of calibgraph.runner, with ``InputSpec`` and ``Path`` in scope)
    in a fresh interpreter leaves matplotlib unimported, and the report's plot ``drawn`` exists."""
    import subprocess
    import sys

    code = ("import sys; from pathlib import Path; from calibgraph.runner import InputSpec, run; "
            f"{run_call}; print('matplotlib' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().splitlines()[-1] == "False", done.stdout[-500:]
    assert drawn.is_file()  # the report was drawn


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
