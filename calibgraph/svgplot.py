"""Plots as SVG, with nothing but NumPy: the IMU and magnetometer reports' figures.

Importing matplotlib alone takes longer than a whole ``calibgraph run`` of the IMU pipeline, so
the reports that run by default draw their plots here instead. A :class:`Figure` holds axes at
fixed pixel boxes (no layout pass); each :class:`Axes` holds series (lines, dots, bars, shaded
spans, bands between two lines, reference lines, text, legend notes), two :class:`Scale` s (linear
or log, optionally whole-number ticks, optionally inverted,
optionally shared with other axes so that before and after are drawn on one scale), labels with
units, a title and a legend beside the axes, off the data (``frame=False`` leaves out frame, grid and
ticks, for a drawing of its own such as a skyplot's rings). ``Figure.svg()`` is a standalone SVG
document that is also valid inline in HTML; ``Figure.save`` writes it to a ``.svg`` file.

The figure keeps every sample it is given (tests read them back), and cuts them to what the
pixels show only when drawing: a line to the smallest and largest sample of each pixel column
(``envelope``: a one-sample spike stays), dots to one per dot-sized cell (``thin_points``), a
band to each pixel column's outermost edges, a path that is no function of x (a track, with
``path=True``) to one point per pixel it passes (``thin_path``).
Text widths are estimated from the character count (no font metrics): titles that would not fit
are set smaller.

Raster content (a camera image, a heat map) is an ``<image>`` with an embedded PNG
(:meth:`Axes.image`, encoded with OpenCV, imported only then), resampled to the pixels its extent
covers; :meth:`Axes.colorbar` puts a colour bar (viridis, ticked) among the legend entries.
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

COLORS = ("#d62728", "#2ca02c", "#1f77b4", "#ff7f0e", "#9467bd", "#8c564b", "#7f7f7f")
# viridis at 0, 1/4, 1/2, 3/4 and 1, for a sequence of dots coloured by their order
_VIRIDIS = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], float)

FONT = 12.0  # px: tick labels, axis labels, legend
CHAR = 0.56  # a character's width in font sizes, on average (sans-serif)
TEXT = "#222"


# --- decimation -------------------------------------------------------------------------------

def envelope(t: np.ndarray, y: np.ndarray, columns: int) -> tuple[np.ndarray, np.ndarray]:
    """The samples of ``y(t)`` (``t`` increasing) that a plot ``columns`` pixels wide shows: in
    each column of the time span, the smallest and the largest, in time order. A line through them
    covers the same pixels as the full series: every column keeps its extremes, so a one-sample
    spike stays; the first and last samples are kept too. Series no longer than two samples a
    column (or not increasing in ``t``) are returned as they are; samples that are not finite are
    dropped."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    ok = np.isfinite(t) & np.isfinite(y)
    if not ok.all():
        t, y = t[ok], y[ok]
    n, columns = len(t), max(int(columns), 1)
    if n <= 2 * columns or not t[-1] > t[0] or np.any(np.diff(t) < 0):
        return t, y
    col = np.minimum(((t - t[0]) * (columns / (t[-1] - t[0]))).astype(np.int64), columns - 1)
    first = np.flatnonzero(np.r_[True, col[1:] != col[:-1]])  # t increases: each column is one run
    last = np.r_[first[1:], n] - 1
    order = np.lexsort((y, col))  # by column, then value: a run's first is its minimum, last its maximum
    keep = np.unique(np.concatenate([order[first], order[last], [0, n - 1]]))  # and the ends
    return t[keep], y[keep]


def thin_points(x: np.ndarray, y: np.ndarray, nx: int, ny: int,
                xlim: tuple[float, float] | None = None, ylim: tuple[float, float] | None = None) -> np.ndarray:
    """Indices (increasing) of one point per occupied cell of an ``nx`` x ``ny`` grid over the
    limits (the data's by default): dots a cell apart or less draw the same pixels once the
    cell is a dot's size. Points beyond the limits fall in the border cells."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.flatnonzero(np.isfinite(x) & np.isfinite(y))
    if len(ok) <= nx * ny // 4 and len(ok) < 2000:
        return ok

    def cell(v: np.ndarray, lim: tuple[float, float] | None, k: int) -> np.ndarray:
        lo, hi = (float(np.min(v)), float(np.max(v))) if lim is None else lim
        scale = k / (hi - lo) if hi > lo else 0.0
        return np.clip(((v - lo) * scale).astype(np.int64), 0, k - 1)

    ix, iy = cell(x[ok], xlim, nx), cell(y[ok], ylim, ny)
    _, first = np.unique(ix * ny + iy, return_index=True)
    return ok[np.sort(first)]


def thin_path(x: np.ndarray, y: np.ndarray, nx: int, ny: int,
              xlim: tuple[float, float] | None = None, ylim: tuple[float, float] | None = None) -> np.ndarray:
    """Indices (increasing) of the points of a path (in order, not a function of x: a track) that
    a line through them needs on an ``nx`` x ``ny`` grid over the limits (the data's by default):
    of consecutive points in one cell only the first, and the path's last point. A line through
    them strays from the full path by less than a cell. Points that are not finite are dropped."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.flatnonzero(np.isfinite(x) & np.isfinite(y))
    if len(ok) <= 2 * (nx + ny):
        return ok

    def cell(v: np.ndarray, lim: tuple[float, float] | None, k: int) -> np.ndarray:
        lo, hi = (float(np.min(v)), float(np.max(v))) if lim is None else lim
        scale = k / (hi - lo) if hi > lo else 0.0
        return np.clip(np.floor((v - lo) * scale), -1, k).astype(np.int64)

    c = cell(x[ok], xlim, nx) * (ny + 2) + cell(y[ok], ylim, ny)
    keep = np.r_[True, c[1:] != c[:-1]]
    keep[-1] = True
    return ok[keep]


def _band_columns(px: np.ndarray, top: np.ndarray, bottom: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A band's edges (pixels, ``px`` increasing) cut to its pixel columns: in each, the topmost
    top and the bottommost bottom at the column's first and last sample; short bands as they are."""
    n = len(px)
    columns = int(px[-1] - px[0]) + 2 if n else 0
    if n <= 2 * columns or np.any(np.diff(px) < 0):
        return px, top, bottom
    col = np.floor(px - px[0]).astype(np.int64)
    first = np.flatnonzero(np.r_[True, col[1:] != col[:-1]])
    last = np.r_[first[1:], n] - 1
    lo, hi = np.minimum.reduceat(top, first), np.maximum.reduceat(bottom, first)
    xs = np.stack([px[first], px[last]], 1).ravel()
    return xs, np.repeat(lo, 2), np.repeat(hi, 2)


# --- colours, text ----------------------------------------------------------------------------

def sequential(fraction: np.ndarray) -> list[str]:
    """Colours (viridis) for values in [0, 1]: dark blue to yellow, as ``#rrggbb``."""
    return ["#%02x%02x%02x" % tuple(int(c) for c in row) for row in viridis_rgb(fraction)]


def viridis_rgb(fraction: np.ndarray) -> np.ndarray:
    """RGB (uint8, one more axis of 3) of viridis for values in [0, 1] (NaN as 0)."""
    f = np.clip(np.nan_to_num(np.asarray(fraction, float), nan=0.0), 0.0, 1.0) * (len(_VIRIDIS) - 1)
    i = np.minimum(f.astype(int), len(_VIRIDIS) - 2)
    rgb = _VIRIDIS[i] + (f - i)[..., None] * (_VIRIDIS[i + 1] - _VIRIDIS[i])
    return np.round(rgb).astype(np.uint8)


def png_data_uri(raster: np.ndarray, width: int | None = None, height: int | None = None,
                 nearest: bool = False) -> str:
    """``raster`` (uint8 grey, or RGB) as a ``data:image/png;base64,`` URI, resampled to ``width``
    x ``height`` pixels where given: shrunk by area averaging, enlarged only when ``nearest``
    (cells kept sharp; a smooth image is left for the renderer to enlarge)."""
    import base64

    import cv2

    a = np.ascontiguousarray(raster)
    if a.dtype != np.uint8:
        a = np.clip(np.round(a), 0, 255).astype(np.uint8)
    if width is not None and height is not None:
        w, h = max(int(round(width)), 1), max(int(round(height)), 1)
        if nearest:
            a = cv2.resize(a, (w, h), interpolation=cv2.INTER_NEAREST)
        elif w < a.shape[1] or h < a.shape[0]:
            a = cv2.resize(a, (min(w, a.shape[1]), min(h, a.shape[0])), interpolation=cv2.INTER_AREA)
    if a.ndim == 3:
        a = np.ascontiguousarray(a[..., ::-1])  # OpenCV writes BGR
    ok, buf = cv2.imencode(".png", a)
    if not ok:
        raise ValueError("PNG encoding failed")
    return "data:image/png;base64," + base64.b64encode(buf.tobytes()).decode("ascii")


def text_width(text: str, size: float = FONT) -> float:
    """Estimated width in pixels of the longest line of ``text``."""
    return max(len(line) for line in text.split("\n")) * CHAR * size


def _text(x: float, y: float, text: str, *, size: float = FONT, anchor: str = "middle", color: str = TEXT,
          rotate: bool = False, baseline: str = "alphabetic") -> str:
    """A ``<text>`` at (x, y), its lines (split at newlines) stacked downwards. ``baseline``
    "hanging" puts the first line's top at y, "central" its middle (shifted by hand: renderers
    differ in ``dominant-baseline``); ``rotate`` turns it to read upwards about (x, y)."""
    shift = {"alphabetic": 0.0, "hanging": 0.78, "central": 0.36}[baseline] * size
    transform = f" transform='rotate(-90 {x:.1f} {y:.1f})'" if rotate else ""
    spans = "".join(f"<tspan x='{x:.1f}' dy='{shift if k == 0 else 1.15 * size:.1f}'>{html.escape(line)}</tspan>"
                    for k, line in enumerate(text.split("\n")))
    return (f"<text x='{x:.1f}' y='{y:.1f}' font-size='{size:g}' text-anchor='{anchor}' fill='{color}'"
            f"{transform}>{spans}</text>")


def _fit(text: str, width: float, size: float) -> float:
    """The font size, at most ``size``, at which ``text`` fits ``width`` pixels."""
    return min(size, max(width / max(text_width(text, 1.0), 1.0), 7.0))


def _points(px: np.ndarray, py: np.ndarray) -> str:
    return " ".join(f"{a:.1f},{b:.1f}" for a, b in zip(px.tolist(), py.tolist()))


def _dash(style: str | None, width: float) -> str:
    pattern = {None: "", "-": "", "--": f"{4 * width + 2:g},{2 * width + 2:g}", ":": f"{width:g},{1.6 * width + 1:g}"}[style]
    return f" stroke-dasharray='{pattern}'" if pattern else ""


# --- scales -----------------------------------------------------------------------------------

def _format(v: float, step: float) -> str:
    """A tick label: as many decimals as the step needs, a true minus sign."""
    if v == 0:
        return "0"
    if abs(v) >= 1e6 or abs(v) < 1e-4:
        text = f"{v:.3g}"
    else:
        text = f"{v:.{max(0, -math.floor(math.log10(step) + 1e-9))}f}" if step < 1 else f"{v:.0f}"
    return text.replace("-", "−")


@dataclass
class Scale:
    """How one axis maps data to pixels: linear or log, whole-number ticks or any, limits set or
    taken from the data (with 5 % margins), and the axes it shares its limits with. Set ``log``
    before adding series: a log scale's extent counts only the positive values."""

    log: bool = False
    integer: bool = False
    invert: bool = False  # values increasing leftwards / downwards (NED's down drawn down)
    fixed: tuple[float, float] | None = None
    ticks_at: list[tuple[float, str]] | None = None  # fixed ticks: (value, label)
    extents: list[tuple[float, float]] = field(default_factory=list)  # the data's, per series
    shared: list["Scale"] | None = None  # the scales drawn with the same limits (itself included)

    def include(self, values: np.ndarray) -> None:
        """Widen the data's extent to ``values`` (on a log scale, the positive ones)."""
        v = np.asarray(values, float).ravel()
        v = v[np.isfinite(v) & (v > 0 if self.log else True)]
        if len(v):
            self.extents.append((float(v.min()), float(v.max())))

    def limits(self) -> tuple[float, float]:
        """The limits drawn: the set ones of any shared scale, else the union of their data's."""
        group = self.shared or [self]
        for s in group:
            if s.fixed is not None:
                return s.fixed
        spans = [e for s in group for e in s.extents]
        if not spans:
            return (1.0, 10.0) if self.log else (0.0, 1.0)
        lo, hi = min(e[0] for e in spans), max(e[1] for e in spans)
        if self.log:
            a, b = math.log10(lo), math.log10(hi)
            pad = 0.05 * (b - a) if b > a else 0.5
            return 10 ** (a - pad), 10 ** (b + pad)
        pad = 0.05 * (hi - lo) if hi > lo else max(abs(lo) * 0.05, 0.5)
        return lo - pad, hi + pad

    def tick_values(self, lo: float, hi: float, count: int = 6) -> np.ndarray:
        """About ``count`` ticks in [lo, hi] at 1, 2 or 5 times a power of ten (whole numbers on an
        integer scale); on a log scale, decades (with 2 and 5 between where there are few)."""
        if self.ticks_at is not None:
            return np.array([v for v, _ in self.ticks_at if lo <= v <= hi])
        if self.log:
            a, b = math.floor(math.log10(lo)), math.ceil(math.log10(hi))
            every = max(1, math.ceil((b - a + 1) / (1.5 * count)))  # decade labels are short: more of them
            decades = [10.0**k for k in range(a, b + 1, every)]
            mantissas = (1, 2, 5) if b - a < 3 else (1,)
            ticks = [d * m for d in decades for m in mantissas]
            return np.array([v for v in ticks if lo * (1 - 1e-9) <= v <= hi * (1 + 1e-9)])
        raw = (hi - lo) / max(count, 1)
        if raw <= 0:
            return np.array([lo])
        power = 10.0 ** math.floor(math.log10(raw))
        steps = [m * power for m in (0.1, 0.2, 0.5, 1, 2, 5, 10)]
        k = next(k for k, step in enumerate(steps) if step >= raw * (1 - 1e-9))
        while True:  # the step that gives about ``count`` ticks, or a finer one if that gives fewer than 3
            step = max(steps[k], 1.0) if self.integer else steps[k]
            first, last = math.ceil(lo / step - 1e-9), math.floor(hi / step + 1e-9)
            if last - first >= 2 or k == 0 or (self.integer and step == 1.0):
                break
            k -= 1
        ticks = np.arange(first, last + 1) * step
        return np.where(np.abs(ticks) < step * 1e-9, 0.0, ticks)

    def labels(self, ticks: np.ndarray) -> list[str]:
        if self.ticks_at is not None:
            names = dict(self.ticks_at)
            return [names[v] for v in ticks.tolist()]
        if self.log:
            return [f"{v:g}".replace("-", "−") for v in ticks.tolist()]
        if len(ticks) > 1:
            step = float(np.min(np.diff(ticks)))
        else:  # one tick: its own magnitude sets the decimals
            step = abs(float(ticks[0])) if len(ticks) and ticks[0] != 0 else 1.0
        return [_format(v, step) for v in ticks.tolist()]


def share(scales: Sequence[Scale]) -> None:
    """Draw ``scales`` with one set of limits (the union of their data, or any one's set limits)."""
    group = list(scales)
    for s in group:
        s.shared = group


# --- series -----------------------------------------------------------------------------------

@dataclass
class Series:
    """What an axes draws: ``kind`` is line, dots, bars, span, band, hline, vline, text or note;
    ``x``, ``y`` the data (bars: centres and heights; span: starts and ends; band: x and the two
    edges, n x 2; text: one position; note: none, only its legend label)."""

    kind: str
    x: np.ndarray
    y: np.ndarray
    color: str | Sequence[str] = TEXT
    label: str = ""
    width: float = 1.0  # line width, dot diameter or bar width (data units)
    style: str | None = None  # line: "-", "--", ":"; dots: "o", "s", "+", "x", "o-open", "s-open"
    alpha: float = 1.0
    text: str = ""
    offset: tuple[float, float] = (0.0, 0.0)  # text: px right and up of its position
    path: bool = False  # line: not a function of x (a track): thinned along the path when drawn
    raster: np.ndarray | None = None  # image: rows x columns, uint8 grey or rows x columns x 3 RGB
    nearest: bool = False  # image: cells kept sharp (a heat map), else smoothed when resampled


class Axes:
    """One plot area: a pixel box in the figure, an x and a y :class:`Scale`, series, labels, a
    title and a legend beside it (``legend=True``). ``twin()`` gives a second y scale on the right."""

    def __init__(self, box: tuple[float, float, float, float]):
        self.box = box  # left, top, width, height in px
        self.x, self.y = Scale(), Scale()
        self.series: list[Series] = []
        self.title = self.xlabel = self.ylabel = ""
        self.title_size = 13.0
        self.ylabel_color = TEXT
        self.legend = False
        self.legend_title = ""  # above the legend's entries
        self.equal = False  # one data unit the same number of pixels on both axes (limits widened)
        self.show_xticks = True  # tick labels (off on axes above another that shares x)
        self.xticks_vertical = False  # x tick labels turned to read upwards (many long category names)
        self.frame = True  # frame, grid, ticks and tick labels (off: a drawing of its own, e.g. polar rings)
        self.right: Axes | None = None  # a twin, drawn over this box with its y scale on the right
        self.is_twin = False

    # adding series
    def _add(self, s: Series, xs: np.ndarray | None, ys: np.ndarray | None) -> Series:
        if xs is not None:
            self.x.include(xs)
        if ys is not None:
            self.y.include(ys)
        self.series.append(s)
        return s

    def line(self, x, y, color: str = TEXT, width: float = 1.0, style: str | None = "-", label: str = "",
             alpha: float = 1.0, path: bool = False) -> Series:
        """A line through (x, y); NaNs break it. Long series are drawn as their pixel envelope;
        ``path=True`` (a track, not a function of x): as one point per pixel it passes."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        return self._add(Series("line", x, y, color, label, width, style, alpha, path=path), x, y)

    def band(self, x, low, high, color: str = "#d9d9d9", alpha: float = 1.0, label: str = "") -> Series:
        """A filled band between two lines over ``x`` (increasing), ``low`` to ``high`` (±sigma);
        NaNs break it. Long bands are drawn as each pixel column's outermost edges."""
        x = np.asarray(x, float)
        edges = np.stack([np.asarray(low, float), np.asarray(high, float)], axis=1)
        return self._add(Series("band", x, edges, color, label, alpha=alpha), x, edges)

    def note(self, label: str) -> Series:
        """A legend entry without a symbol or data: a statistic, a count of what is not shown."""
        s = Series("note", np.array([]), np.array([]), TEXT, label)
        self.series.append(s)
        return s

    def image(self, array, extent: Sequence[float], vmin: float | None = None, vmax: float | None = None,
              nearest: bool = False) -> Series:
        """A raster over ``extent`` = (x at the left edge of column 0, x at the right edge of the
        last column, y at the top edge of row 0, y at the bottom edge of the last row), in data units:
        uint8 grey (rows x columns), RGB (rows x columns x 3, uint8), or values (float, 2-D) drawn
        in viridis from ``vmin`` to ``vmax`` (their range by default). Written as an embedded PNG
        resampled to the pixels it covers; ``nearest`` keeps cells sharp (a heat map)."""
        a = np.asarray(array)
        if a.ndim == 2 and a.dtype != np.uint8:
            v = a.astype(float)
            lo = float(np.nanmin(v)) if vmin is None else float(vmin)
            hi = float(np.nanmax(v)) if vmax is None else float(vmax)
            a = viridis_rgb((v - lo) / (hi - lo) if hi > lo else np.zeros_like(v))
        x0, x1, y0, y1 = (float(e) for e in extent)
        s = Series("image", np.array([x0, x1]), np.array([y0, y1]), raster=a, nearest=nearest)
        return self._add(s, s.x, s.y)

    def colorbar(self, vmin: float, vmax: float, label: str, integer: bool = False, height: float = 180.0) -> Series:
        """A colour bar (viridis, ``vmin`` at the bottom, ``vmax`` at the top, ``height`` px, ticked;
        whole numbers with ``integer``) among the legend entries, under ``label``."""
        s = Series("colorbar", np.array([float(vmin), float(vmax)]), np.array([]), TEXT, label, float(height),
                   "integer" if integer else None)
        self.series.append(s)
        return s

    def dots(self, x, y, color: str | Sequence[str] = TEXT, size: float = 3.0, label: str = "",
             alpha: float = 1.0, marker: str = "o") -> Series:
        """Markers of ``size`` px at (x, y): circles, squares ("s"), plus signs ("+"), crosses
        ("x"), outlines ("o-open", "s-open", "^-open": a triangle, apex up) or stars ("*"); ``color``
        may give one colour per dot. Dense clouds keep one dot per dot-sized cell."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        return self._add(Series("dots", x, y, color, label, size, marker, alpha), x, y)

    def bars(self, x, heights, width: float = 0.8, color: str | Sequence[str] = COLORS[2], label: str = "") -> Series:
        """Bars centred on ``x``, ``width`` data units wide, from 0 (from the bottom on a log scale)."""
        x, h = np.asarray(x, float), np.asarray(heights, float)
        self.x.include(np.concatenate([x - width / 2, x + width / 2]))
        self.y.include(h if self.y.log else np.append(h, 0.0))
        return self._add(Series("bars", x, h, color, label, width), None, None)

    def spans(self, starts, ends, color: str = "#d9d9d9", alpha: float = 1.0, label: str = "") -> Series:
        """Shaded bands over the axes' height, from each start to its end along x."""
        a, b = np.atleast_1d(np.asarray(starts, float)), np.atleast_1d(np.asarray(ends, float))
        return self._add(Series("span", a, b, color, label, alpha=alpha), np.concatenate([a, b]), None)

    def hline(self, y: float, color: str = TEXT, width: float = 1.0, style: str | None = "-", label: str = "") -> Series:
        return self._add(Series("hline", np.array([]), np.array([float(y)]), color, label, width, style), None, [y])

    def vline(self, x: float, color: str = TEXT, width: float = 1.0, style: str | None = "-", label: str = "") -> Series:
        return self._add(Series("vline", np.array([float(x)]), np.array([]), color, label, width, style), [x], None)

    def text(self, x: float, y: float, text: str, color: str = TEXT, size: float = 11.0,
             anchor: str = "middle", dx: float = 0.0, dy: float = 0.0) -> Series:
        """Text at (x, y) in data units, moved by (dx, dy) px (dy up); not part of the limits."""
        s = Series("text", np.array([float(x)]), np.array([float(y)]), color, "", size, anchor, text=text, offset=(dx, dy))
        self.series.append(s)
        return s

    def twin(self) -> "Axes":
        """A second y scale on the right of the same box, sharing x; its legend entries join this
        axes' legend."""
        other = Axes(self.box)
        other.x, other.is_twin = self.x, True
        self.right = other
        return other

    # reading back
    def limits(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """The x and y limits drawn (for ``equal``, widened so both axes have one pixel size)."""
        (x0, x1), (y0, y1) = self.x.limits(), self.y.limits()
        if self.equal and not (self.x.log or self.y.log):
            w, h = self.box[2], self.box[3]
            per_px = max((x1 - x0) / w, (y1 - y0) / h)
            cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
            x0, x1, y0, y1 = cx - per_px * w / 2, cx + per_px * w / 2, cy - per_px * h / 2, cy + per_px * h / 2
        return (x0, x1), (y0, y1)

    @property
    def xlim(self) -> tuple[float, float]:
        return self.limits()[0]

    @property
    def ylim(self) -> tuple[float, float]:
        return self.limits()[1]

    def legend_entries(self) -> list[Series]:
        own = [s for s in self.series if s.label]
        return own + (self.right.legend_entries() if self.right is not None else [])

    def legend_box(self) -> tuple[float, float, float, float]:
        """Where the legend is drawn (left, top, width, height in px): right of the axes, past the
        twin's tick labels and label if there is one."""
        left, top, w, _ = self.box
        x = left + w + 12 + (self._right_axis_width() if self.right is not None else 0)
        entries = self.legend_entries()
        width = max((_legend_width(s) for s in entries), default=30)
        height = sum(_legend_height(s) for s in entries)
        if self.legend_title:
            width = max(width, text_width(self.legend_title, FONT - 1))
            height += self._legend_title_height()
        return x, top, width, height

    def _legend_title_height(self) -> float:
        return 1.15 * (FONT - 1) * (self.legend_title.count("\n") + 1) + 6 if self.legend_title else 0.0

    def _right_axis_width(self) -> float:
        assert self.right is not None
        ticks = self.right.y.labels(self.right.y.tick_values(*self.right.ylim, count=self._ticks_y()))
        return 22 + max((text_width(t, FONT - 1) for t in ticks), default=0) + 1.15 * FONT * (
            self.right.ylabel.count("\n") + 1)

    def _ticks_x(self) -> int:
        return max(4, int(self.box[2] / 70))

    def _ticks_y(self) -> int:
        return max(2, int(self.box[3] / 45))

    # drawing
    def _mappers(self):
        (x0, x1), (y0, y1) = self.limits()
        left, top, w, h = self.box

        def mapper(lo: float, hi: float, log: bool, start: float, length: float, flip: bool):
            a, b = (math.log10(lo), math.log10(hi)) if log else (lo, hi)
            k = length / (b - a) if b != a else 0.0

            def f(v):
                v = np.asarray(v, float)
                if log:
                    with np.errstate(divide="ignore", invalid="ignore"):
                        v = np.where(v > 0, np.log10(np.where(v > 0, v, 1.0)), np.nan)
                p = (v - a) * k
                p = np.clip(p, -50 * length, 51 * length)  # far outside: clipped by the box anyway
                return start + length - p if flip else start + p
            return f

        return (mapper(x0, x1, self.x.log, left, w, self.x.invert),
                mapper(y0, y1, self.y.log, top, h, not self.y.invert))

    def svg(self, clip_id: str) -> str:
        left, top, w, h = self.box
        fx, fy = self._mappers()
        out = [f"<clipPath id='{clip_id}'><rect x='{left:.1f}' y='{top:.1f}' width='{w:.1f}' height='{h:.1f}'/></clipPath>"]
        if not self.is_twin and self.frame:
            out.append(self._grid(fx, fy))
        out.append(f"<g clip-path='url(#{clip_id})'>")
        out += [_draw(s, self, fx, fy) for s in self.series if s.kind not in ("text", "note", "colorbar")]
        out.append("</g>")
        out += [_draw(s, self, fx, fy) for s in self.series if s.kind == "text"]
        out.append(self._axes_lines(fx, fy))
        if self.legend:
            out.append(self._legend())
        return "".join(out)

    def _grid(self, fx, fy) -> str:
        left, top, w, h = self.box
        lines = [f"M{p:.1f} {top:.1f}v{h:.1f}" for p in fx(self.x.tick_values(*self.xlim, count=self._ticks_x())).tolist()]
        lines += [f"M{left:.1f} {p:.1f}h{w:.1f}" for p in fy(self.y.tick_values(*self.ylim, count=self._ticks_y())).tolist()]
        return f"<path d='{' '.join(lines)}' stroke='#ececec' stroke-width='1' fill='none'/>"

    def _axes_lines(self, fx, fy) -> str:
        """Frame, ticks, tick labels, axis labels and title."""
        left, top, w, h = self.box
        size = FONT - 1
        out, marks = [], []
        if self.is_twin:
            ticks = self.y.tick_values(*self.ylim, count=self._ticks_y())
            for p, text in zip(fy(ticks).tolist(), self.y.labels(ticks)):
                marks.append(f"M{left + w:.1f} {p:.1f}h5")
                out.append(_text(left + w + 8, p, text, size=size, anchor="start", baseline="central"))
            width = max((text_width(t, size) for t in self.y.labels(ticks)), default=0)
            out.append(_text(left + w + 22 + width, top + h / 2, self.ylabel, anchor="middle", rotate=True,
                             color=self.ylabel_color, baseline="hanging"))
            return f"<path d='{' '.join(marks)}' stroke='#444' fill='none'/>" + "".join(out)
        if not self.frame:  # only the axis labels and the title
            return self._labels_only()
        out.append(f"<rect x='{left:.1f}' y='{top:.1f}' width='{w:.1f}' height='{h:.1f}' fill='none' stroke='#444'/>")
        ticks = self.x.tick_values(*self.xlim, count=self._ticks_x())
        xlabels = self.x.labels(ticks)
        for p, text in zip(fx(ticks).tolist(), xlabels):
            marks.append(f"M{p:.1f} {top + h:.1f}v5")
            if self.show_xticks and self.xticks_vertical:  # reading upwards, ending below the tick
                out.append(_text(p, top + h + 8, text, size=size, anchor="end", rotate=True, baseline="central"))
            elif self.show_xticks:
                out.append(_text(p, top + h + 8, text, size=size, baseline="hanging"))
        if self.xlabel:
            below = 26 if not self.xticks_vertical else 18 + max((text_width(t, size) for t in xlabels), default=0)
            out.append(_text(left + w / 2, top + h + below, self.xlabel, baseline="hanging"))
        ticks = self.y.tick_values(*self.ylim, count=self._ticks_y())
        labels = self.y.labels(ticks)
        for p, text in zip(fy(ticks).tolist(), labels):
            marks.append(f"M{left:.1f} {p:.1f}h-5")
            out.append(_text(left - 8, p, text, size=size, anchor="end", baseline="central"))
        if self.ylabel:
            width = max((text_width(t, size) for t in labels), default=0)
            lines = self.ylabel.count("\n") + 1  # hanging, rotated: the lines extend rightwards from x
            out.append(_text(left - 14 - width - 1.15 * FONT * lines, top + h / 2, self.ylabel, rotate=True,
                             color=self.ylabel_color, baseline="hanging"))
        if self.title:
            size = _fit(self.title, w + 100, self.title_size)
            out.append(_text(left + w / 2, top - 8, self.title, size=size))
        return f"<path d='{' '.join(marks)}' stroke='#444' fill='none'/>" + "".join(out)

    def _labels_only(self) -> str:
        """Axis labels and title of an axes without a frame (``frame=False``): no ticks to clear."""
        left, top, w, h = self.box
        out = []
        if self.xlabel:
            out.append(_text(left + w / 2, top + h + 10, self.xlabel, baseline="hanging"))
        if self.ylabel:
            lines = self.ylabel.count("\n") + 1
            out.append(_text(left - 10 - 1.15 * FONT * lines, top + h / 2, self.ylabel, rotate=True,
                             color=self.ylabel_color, baseline="hanging"))
        if self.title:
            out.append(_text(left + w / 2, top - 8, self.title, size=_fit(self.title, w + 100, self.title_size)))
        return "".join(out)

    def _legend(self) -> str:
        x, y, _, _ = self.legend_box()
        out = []
        if self.legend_title:
            out.append(_text(x, y + 0.5 * FONT + 1, self.legend_title, size=FONT - 1, anchor="start",
                             baseline="central", color="#555"))
            y += self._legend_title_height()
        for s in self.legend_entries():
            mid = y + 0.5 * FONT + 1
            if s.kind == "note":  # no symbol: the text where the symbols are
                out.append(_text(x, mid, s.label, size=FONT - 1, anchor="start", baseline="central"))
            elif s.kind == "colorbar":  # the label, the bar under it, ticks on its right
                out.append(_text(x, mid, s.label, size=FONT - 1, anchor="start", baseline="central"))
                out.append(_colorbar(s, x, y + _colorbar_label_height(s)))
            else:
                out.append(_legend_symbol(s, x, mid))
                out.append(_text(x + 26, mid, s.label, size=FONT - 1, anchor="start", baseline="central"))
            y += _legend_height(s)
        return "".join(out)


def _legend_height(s: Series) -> float:
    if s.kind == "colorbar":
        return _colorbar_label_height(s) + s.width + 0.5 * FONT + 8
    return 1.15 * (FONT - 1) * (s.label.count("\n") + 1) + 6


def _legend_width(s: Series) -> float:
    if s.kind == "colorbar":
        labels = _colorbar_ticks(s)[1]
        return max(text_width(s.label, FONT - 1), 22 + max((text_width(t, FONT - 1) for t in labels), default=0))
    return 30 + text_width(s.label, FONT - 1)


def _colorbar_label_height(s: Series) -> float:
    return 1.15 * (FONT - 1) * (s.label.count("\n") + 1) + 6


def _colorbar_ticks(s: Series) -> tuple[np.ndarray, list[str]]:
    lo, hi = float(s.x[0]), float(s.x[1])
    scale = Scale(integer=s.style == "integer")
    if not hi > lo:
        ticks = np.array([lo])
    else:
        ticks = scale.tick_values(lo, hi, count=max(2, int(s.width / 40)))
    return ticks, scale.labels(ticks)


def _colorbar(s: Series, x: float, top: float) -> str:
    """A vertical viridis bar of ``s.width`` px from ``top``, 14 px wide, ticks and labels right of it."""
    h = int(round(s.width))
    lo, hi = float(s.x[0]), float(s.x[1])
    ramp = viridis_rgb(np.linspace(1.0, 0.0, h))[:, None, :].repeat(14, axis=1)
    out = [f"<image x='{x:.1f}' y='{top:.1f}' width='14' height='{h}' preserveAspectRatio='none' "
           f"href='{png_data_uri(ramp)}'/>",
           f"<rect x='{x:.1f}' y='{top:.1f}' width='14' height='{h}' fill='none' stroke='#444'/>"]
    ticks, labels = _colorbar_ticks(s)
    marks = []
    for v, text in zip(ticks.tolist(), labels):
        p = top + h * (1 - (v - lo) / (hi - lo)) if hi > lo else top + h / 2
        marks.append(f"M{x + 14:.1f} {p:.1f}h4")
        out.append(_text(x + 21, p, text, size=FONT - 1, anchor="start", baseline="central"))
    out.append(f"<path d='{' '.join(marks)}' stroke='#444' fill='none'/>")
    return "".join(out)


def _legend_symbol(s: Series, x: float, y: float) -> str:
    color = s.color if isinstance(s.color, str) else s.color[len(s.color) // 2]
    if s.kind in ("line", "hline", "vline"):
        return (f"<path d='M{x:.1f} {y:.1f}h20' stroke='{color}' stroke-width='{s.width:g}' "
                f"stroke-opacity='{s.alpha:g}'{_dash(s.style, s.width)} fill='none'/>")
    if s.kind == "dots":
        return _markers(np.array([x + 10]), np.array([y]), max(s.width, 5.0), s.style or "o", color, 1.0)
    return (f"<rect x='{x:.1f}' y='{y - 5:.1f}' width='20' height='10' fill='{color}' "
            f"fill-opacity='{max(s.alpha, 0.3):g}'/>")


def _markers(px: np.ndarray, py: np.ndarray, size: float, marker: str, color: str, alpha: float) -> str:
    """Markers of one colour as one path: round-capped zero-length strokes draw the dots."""
    if not len(px):
        return ""
    xs, ys = px.tolist(), py.tolist()
    if marker == "+":
        r = size / 2
        d = "".join(f"M{a - r:.1f} {b:.1f}h{size:.1f}M{a:.1f} {b - r:.1f}v{size:.1f}" for a, b in zip(xs, ys))
        return f"<path d='{d}' stroke='{color}' stroke-width='1.2' stroke-opacity='{alpha:g}' fill='none'/>"
    if marker == "s":
        r = size / 2
        d = "".join(f"M{a - r:.1f} {b - r:.1f}h{size:.1f}v{size:.1f}h{-size:.1f}Z" for a, b in zip(xs, ys))
        return f"<path d='{d}' fill='{color}' fill-opacity='{alpha:g}'/>"
    if marker == "x":
        r = size / 2
        d = "".join(f"M{a - r:.1f} {b - r:.1f}l{size:.1f} {size:.1f}M{a - r:.1f} {b + r:.1f}l{size:.1f} {-size:.1f}"
                    for a, b in zip(xs, ys))
        return (f"<path d='{d}' stroke='{color}' stroke-width='{max(1.0, size / 4):.2g}' stroke-opacity='{alpha:g}' "
                f"fill='none'/>")
    if marker == "*":  # five-pointed stars, filled
        angles = np.pi / 2 + np.arange(10) * np.pi / 5
        radii = np.where(np.arange(10) % 2 == 0, size / 2, size / 5)
        sx, sy = radii * np.cos(angles), -radii * np.sin(angles)
        d = "".join("M" + " ".join(f"{a + u:.1f},{b + v:.1f}" for u, v in zip(sx.tolist(), sy.tolist())) + "Z"
                    for a, b in zip(xs, ys))
        return f"<path d='{d}' fill='{color}' fill-opacity='{alpha:g}'/>"
    if marker == "^-open":  # triangles, apex up, outlined 1.3 px wide
        r = size / 2
        d = "".join(f"M{a:.1f} {b - 1.1 * r:.1f}L{a + r:.1f} {b + 0.75 * r:.1f}L{a - r:.1f} {b + 0.75 * r:.1f}Z"
                    for a, b in zip(xs, ys))
        return f"<path d='{d}' stroke='{color}' stroke-width='1.3' stroke-opacity='{alpha:g}' fill='none'/>"
    if marker in ("o-open", "s-open"):  # outlines, 1.5 px wide
        r = size / 2 - 0.75
        if marker == "s-open":
            d = "".join(f"M{a - r:.1f} {b - r:.1f}h{2 * r:.1f}v{2 * r:.1f}h{-2 * r:.1f}Z" for a, b in zip(xs, ys))
        else:
            arc = f"a{r:.1f} {r:.1f} 0 1 0"
            d = "".join(f"M{a - r:.1f} {b:.1f}{arc} {2 * r:.1f} 0{arc} {-2 * r:.1f} 0Z" for a, b in zip(xs, ys))
        return f"<path d='{d}' stroke='{color}' stroke-width='1.5' stroke-opacity='{alpha:g}' fill='none'/>"
    d = "".join(f"M{a:.1f} {b:.1f}h0" for a, b in zip(xs, ys))
    return (f"<path d='{d}' stroke='{color}' stroke-width='{size:g}' stroke-linecap='round' "
            f"stroke-opacity='{alpha:g}' fill='none'/>")


def _runs(valid: np.ndarray) -> list[tuple[int, int]]:
    """(start, end) of each run of True in ``valid``."""
    edges = np.flatnonzero(np.diff(np.r_[0, valid.astype(np.int8), 0]))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


def _draw(s: Series, ax: Axes, fx, fy) -> str:
    """The SVG of one series, cut to what the axes' pixels show."""
    left, top, w, h = ax.box
    if s.kind == "line":
        px, py = fx(s.x), fy(s.y)
        if s.path:  # one point per pixel the path passes (inside the box; beyond it, the border's)
            keep = thin_path(px, py, int(w) + 1, int(h) + 1, (left, left + w + 1), (top, top + h + 1))
            keep = np.union1d(keep, np.flatnonzero(~(np.isfinite(px) & np.isfinite(py))))  # NaNs still break it
            px, py = px[keep], py[keep]
        parts = []
        for a, b in _runs(np.isfinite(px) & np.isfinite(py)):
            cx, cy = envelope(px[a:b], py[a:b], int(abs(px[b - 1] - px[a])) + 2)
            if len(cx) > 1:  # pairs after the first are implicit line-tos
                parts.append("M" + _points(cx, cy))
        d = " ".join(p for p in parts if p)
        return (f"<path d='{d}' stroke='{s.color}' stroke-width='{s.width:g}' stroke-opacity='{s.alpha:g}' "
                f"stroke-linejoin='round'{_dash(s.style, s.width)} fill='none'/>") if d else ""
    if s.kind == "dots":
        px, py = fx(s.x), fy(s.y)
        inside = np.isfinite(px) & np.isfinite(py) & (px >= left - s.width) & (px <= left + w + s.width) \
            & (py >= top - s.width) & (py <= top + h + s.width)
        index = np.flatnonzero(inside)
        cell = max(s.width, 1.0)
        index = index[thin_points(px[index], py[index], int(w / cell) + 1, int(h / cell) + 1,
                                  (left, left + w), (top, top + h))]
        if isinstance(s.color, str):
            return _markers(px[index], py[index], s.width, s.style or "o", s.color, s.alpha)
        return "".join(_markers(px[[i]], py[[i]], s.width, s.style or "o", s.color[i], s.alpha) for i in index.tolist())
    if s.kind == "bars":
        bottom = top + h
        x0, x1 = fx(s.x - s.width / 2), fx(s.x + s.width / 2)
        y1 = fy(s.y)
        base = bottom if ax.y.log else float(fy(0.0))
        colors = [s.color] * len(s.x) if isinstance(s.color, str) else list(s.color)
        return "".join(
            f"<rect x='{a:.1f}' y='{min(t, base):.1f}' width='{max(b - a, 0.5):.1f}' height='{abs(base - t):.1f}' fill='{c}'/>"
            for a, b, t, c in zip(x0.tolist(), x1.tolist(), np.nan_to_num(y1, nan=base).tolist(), colors))
    if s.kind == "band":
        px, pa, pb = fx(s.x), fy(s.y[:, 0]), fy(s.y[:, 1])
        upper, lower = np.fmin(pa, pb), np.fmax(pa, pb)  # on the page: the edge nearer its top, the other
        parts = []
        for a, b in _runs(np.isfinite(px) & np.isfinite(upper) & np.isfinite(lower)):
            cx, ct, cb = _band_columns(px[a:b], upper[a:b], lower[a:b])
            if len(cx) > 1:
                parts.append("M" + _points(cx, ct) + " L" + _points(cx[::-1], cb[::-1]) + "Z")
        d = " ".join(parts)
        return f"<path d='{d}' fill='{s.color}' fill-opacity='{s.alpha:g}' stroke='none'/>" if d else ""
    if s.kind == "image":
        xa, xb = (float(v) for v in fx(s.x))
        ya, yb = (float(v) for v in fy(s.y))
        a = s.raster
        if xb < xa:
            a, (xa, xb) = a[:, ::-1], (xb, xa)
        if yb < ya:
            a, (ya, yb) = a[::-1], (yb, ya)
        return (f"<image x='{xa:.1f}' y='{ya:.1f}' width='{xb - xa:.1f}' height='{yb - ya:.1f}' "
                f"preserveAspectRatio='none' href='{png_data_uri(a, xb - xa, yb - ya, s.nearest)}'/>")
    if s.kind == "span":
        d = "".join(f"M{a:.1f} {top:.1f}H{max(b, a + 0.5):.1f}V{top + h:.1f}H{a:.1f}Z"
                    for a, b in zip(fx(s.x).tolist(), fx(s.y).tolist()))
        return f"<path d='{d}' fill='{s.color}' fill-opacity='{s.alpha:g}'/>"
    if s.kind in ("hline", "vline"):
        d = f"M{left:.1f} {float(fy(s.y[0])):.1f}h{w:.1f}" if s.kind == "hline" else f"M{float(fx(s.x[0])):.1f} {top:.1f}v{h:.1f}"
        return f"<path d='{d}' stroke='{s.color}' stroke-width='{s.width:g}'{_dash(s.style, s.width)} fill='none'/>"
    # text: position in data units, offset in px
    return _text(float(fx(s.x[0])) + s.offset[0], float(fy(s.y[0])) - s.offset[1], s.text, size=s.width,
                 anchor=str(s.style), color=str(s.color))


class Figure:
    """A ``width`` x ``height`` px drawing of axes at fixed boxes, with an optional title.
    ``name`` prefixes the ids inside the SVG, so that several figures can share one HTML page."""

    def __init__(self, width: int, height: int, name: str = "figure", title: str = ""):
        self.width, self.height, self.name, self.title = width, height, name, title
        self.axes: list[Axes] = []

    def add_axes(self, left: float, top: float, width: float, height: float) -> Axes:
        ax = Axes((left, top, width, height))
        self.axes.append(ax)
        return ax

    def grid(self, rows: int = 1, cols: int = 1, *, left: float = 95, right: float = 25, top: float = 45,
             bottom: float = 55, hspace: float = 50, wspace: float = 60, sharex: bool = False, sharey: bool = False,
             width_ratios: Sequence[float] | None = None, height_ratios: Sequence[float] | None = None) -> list[list[Axes]]:
        """A grid of axes with fixed margins and gaps in px (``right`` leaves room for legends);
        ``sharex``/``sharey`` give all of them one x/y scale (x tick labels on the bottom row only)."""
        wr = np.asarray(width_ratios or [1.0] * cols, float)
        hr = np.asarray(height_ratios or [1.0] * rows, float)
        widths = (self.width - left - right - wspace * (cols - 1)) * wr / wr.sum()
        heights = (self.height - top - bottom - hspace * (rows - 1)) * hr / hr.sum()
        xs = left + np.r_[0, np.cumsum(widths + wspace)[:-1]]
        ys = top + np.r_[0, np.cumsum(heights + hspace)[:-1]]
        grid = [[self.add_axes(xs[c], ys[r], widths[c], heights[r]) for c in range(cols)] for r in range(rows)]
        flat = [ax for row in grid for ax in row]
        if sharex:
            share([ax.x for ax in flat])
            for ax in flat[: -cols]:
                ax.show_xticks = False
        if sharey:
            share([ax.y for ax in flat])
        return grid

    def svg(self) -> str:
        """The figure as an SVG document (standalone, and valid inline in HTML)."""
        parts = [f"<svg xmlns='http://www.w3.org/2000/svg' width='{self.width}' height='{self.height}' "
                 f"viewBox='0 0 {self.width} {self.height}' font-family='DejaVu Sans, Arial, sans-serif' "
                 f"style='max-width:100%;height:auto'>",
                 f"<rect width='{self.width}' height='{self.height}' fill='white'/>"]
        if self.title:
            parts.append(_text(self.width / 2, 20, self.title, size=_fit(self.title, self.width - 20, 13.0)))
        for k, ax in enumerate(self.axes):
            parts.append(ax.svg(f"{self.name}-clip{k}"))
            if ax.right is not None:
                parts.append(ax.right.svg(f"{self.name}-clip{k}r"))
        parts.append("</svg>")
        return "\n".join(parts)

    def save(self, path: Path) -> None:
        Path(path).write_text(self.svg(), encoding="utf-8")


__all__ = ["COLORS", "Axes", "Figure", "Scale", "Series", "envelope", "png_data_uri", "sequential", "share", "text_width",
           "thin_path", "thin_points", "viridis_rgb"]
