"""Magnetometer calibrations in the parameters the autopilots load: ArduPilot and PX4.

calibgraph's model is ``m = A (raw - b)`` with ``A = T K``, ``||m|| = F`` (the config's
``field_norm``: 1, or the local field in some unit), raw in units of ``u`` gauss. Both
autopilots apply a symmetric matrix after removing an offset:

- **ArduPilot** (``AP_Compass_Backend::correct_field``): ``mag = DIA/ODI x (COMPASS_SCALE x
  (raw + COMPASS_OFS))`` in milligauss, with the matrix ``[[DIA_X, ODI_X, ODI_Y], [ODI_X, DIA_Y,
  ODI_Z], [ODI_Y, ODI_Z, DIA_Z]]``; the offsets are *added* to the raw field, and COMPASS_SCALE is
  applied only within (1/1.5, 1.5) (``Compass::have_scale_factor``).
- **PX4** (``calibration::Magnetometer::Correct``): ``mag = R_rot x (S x (raw - CAL_MAG0_OFF))`` in
  gauss, ``S = [[XSCALE, XODIAG, YODIAG], [XODIAG, YSCALE, ZODIAG], [YODIAG, ZODIAG, ZSCALE]]``;
  the offsets are *subtracted*.

The mapping. ``A`` is split by its polar decomposition ``A = Q S`` (``S = sqrtm(A^T A)``
symmetric positive definite, ``Q`` a rotation): ``||S (raw - b)|| = ||m||`` exactly, and the
autopilots' corrected field is ``Q^T m`` (scaled), calibgraph's up to the rotation ``Q``. With the
default symmetric ``T``, ``Q`` is a second-order effect of the soft iron (typically < 0.2°); with
a general ``T`` it holds the magnetometer's rotation into the body frame, which a symmetric
soft-iron matrix cannot carry: the exports keep the symmetric factor and warn with the angle lost.
With ``lam`` the gauss per calibrated unit,

    W = lam S / u                              (gauss per gauss)
    PX4:       CAL_MAG0_{X,Y,Z}OFF = u b  (gauss);  {X,Y,Z}SCALE = diag W;  {X,Y,Z}ODIAG = W01, W02, W12
    ArduPilot: COMPASS_OFS = -1000 u b  (mgauss);  COMPASS_SCALE x DIA/ODI = W

The field-norm scaling. calibgraph can normalise the field to 1; the autopilots need a physical
field. When ``field_norm`` is physical (``{value: 48.5, units: uT}``) ``lam`` is that unit in
gauss, and the corrected field has the local strength. When it is normalised (a bare number),
the strength is not known: ``lam`` is chosen so that ``det W = 1``, which keeps the sensor's own
mean scale (as the autopilots' calibrators do, which fit the radius freely). For ArduPilot ``W``
is further split as ``COMPASS_SCALE x M`` with ``det M = 1``: COMPASS_SCALE carries the
correction of the field strength (1 when normalised); where it falls outside ArduPilot's
accepted (1/1.5, 1.5) it is folded into DIA/ODI instead and COMPASS_SCALE set to 1, with a note.

Frames. Both autopilots take the readings the calibration was made from: ArduPilot corrects after
its rotation (COMPASS_ORIENT / AHRS_ORIENTATION), PX4 before its rotation (CAL_MAG0_ROT). Logged
fields (MAVLink, DataFlash MAG) are the corrected body-frame field: record with the compass
calibration reset (offsets 0, diagonals 1, off-diagonals 0, scale 1) and, for PX4, with
CAL_MAG0_ROT = 0 (none), or the exported values will not compose with those in effect.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

# Gauss per unit of each magnetic unit a log or table may hold.
GAUSS_PER = {"gauss": 1.0, "mgauss": 1e-3, "uT": 1e-2, "nT": 1e-5, "tesla": 1e4}

ARDUPILOT_SCALE_RANGE = (1.0 / 1.5, 1.5)  # Compass::have_scale_factor
ARDUPILOT_OFS_MAX_MG = 1800.0  # COMPASS_OFFS_MAX default: larger offsets fail ArduPilot's checks
ARDUPILOT_DIAG_RANGE = (0.2, 5.0)  # CompassCalibrator's accepted diagonals
PX4_FLOAT = 9  # MAV_PARAM_TYPE_REAL32


class ExportError(ValueError):
    """The calibration cannot be written in an autopilot's terms (for example raw counts)."""


def polar(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``A = Q S``: the rotation ``Q`` and the symmetric positive definite ``S = sqrtm(A^T A)``."""
    U, s, Vt = np.linalg.svd(A)
    S = (Vt.T * s) @ Vt
    Q = U @ Vt
    if np.linalg.det(Q) < 0:
        raise ExportError("T K has a negative determinant (a mirrored axis): no rotation maps it to a symmetric matrix")
    return Q, S


def rotation_angle_deg(Q: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(Q) - 1.0) / 2.0, -1.0, 1.0))))


@dataclass(frozen=True)
class MagExport:
    """A calibration in the autopilots' common form: ``corrected_gauss = W (raw_gauss - offset)``."""

    W: np.ndarray  # symmetric, gauss per gauss
    offset: np.ndarray  # gauss, subtracted from the raw field
    lam: float  # gauss per calibrated unit: corrected = lam Q^T m
    Q: np.ndarray  # calibgraph's m = Q (corrected / lam)
    field_gauss: float  # the norm of the corrected field: lam x field_norm
    notes: list[str] = field(default_factory=list)

    @property
    def rotation_deg(self) -> float:
        return rotation_angle_deg(self.Q)


def mag_export(A: np.ndarray, b: np.ndarray, raw_units: str, field_norm: float, field_units: str,
               structure: str = "symmetric") -> MagExport:
    """The autopilot form of ``m = A (raw - b)`` with ``||m|| = field_norm`` in ``field_units``."""
    if raw_units not in GAUSS_PER:
        raise ExportError(f"the raw readings are in {raw_units}, not a magnetic unit: the autopilots need gauss "
                          "(set magnetometer.units to the readings' unit)")
    u = GAUSS_PER[raw_units]
    Q, S = polar(np.asarray(A, float))
    if field_units in GAUSS_PER:
        lam = GAUSS_PER[field_units]
    else:
        lam = u / float(np.linalg.det(S)) ** (1.0 / 3.0)
    W = lam * S / u
    notes = []
    angle = rotation_angle_deg(Q)
    if structure != "symmetric":
        notes.append(
            f"T is {structure}: the autopilots take a symmetric soft-iron matrix, so its rotational part "
            f"(a rotation of {angle:.3f} deg, the magnetometer's turn into the body frame) is not exported: the "
            "corrected field has calibgraph's norm, but its direction differs by that rotation; set the "
            "autopilot's compass orientation to account for it"
        )
    elif angle > 1e-3:
        notes.append(f"the corrected field equals calibgraph's up to a rotation of {angle:.4f} deg (the polar factor of "
                     "T K: a symmetric matrix cannot carry it; norms are identical)")
    if field_units not in GAUSS_PER:
        notes.append(f"field_norm is normalised: the corrected field keeps the sensor's mean scale, "
                     f"{lam * field_norm:.4g} gauss (give field_norm: {{value, units}} for the local field)")
    return MagExport(W, np.asarray(b, float) * u, lam, Q, lam * field_norm, notes)


def _suffix(instance: int) -> str:
    return "" if instance == 0 else str(instance + 1)


def ardupilot_params(exp: MagExport, instance: int = 0) -> tuple[dict[str, float], list[str]]:
    """COMPASS_OFS/DIA/ODI/SCALE of compass ``instance`` (0: COMPASS_OFS_X, 1: COMPASS_OFS2_X, ...)."""
    if not 0 <= instance <= 2:
        raise ExportError(f"ArduPilot has compasses 0-2, not {instance}")
    notes = []
    scale = float(np.linalg.det(exp.W)) ** (1.0 / 3.0)
    if not ARDUPILOT_SCALE_RANGE[0] < scale < ARDUPILOT_SCALE_RANGE[1]:
        notes.append(f"the field-strength correction {scale:.4g} is outside the (0.667, 1.5) ArduPilot applies "
                     "COMPASS_SCALE in: it is folded into DIA/ODI and COMPASS_SCALE set to 1")
        scale = 1.0
    elif abs(scale - 1.0) < 1e-12:
        scale = 1.0
    M = exp.W / scale
    ofs = -1000.0 * exp.offset
    if np.max(np.abs(ofs)) > ARDUPILOT_OFS_MAX_MG:
        notes.append(f"offsets up to {np.max(np.abs(ofs)):.0f} mgauss exceed ArduPilot's default COMPASS_OFFS_MAX "
                     f"({ARDUPILOT_OFS_MAX_MG:.0f}): its pre-arm check will refuse them unless COMPASS_OFFS_MAX is raised; "
                     "a magnetometer this disturbed is better moved away from the source")
    if np.any(np.diag(M) < ARDUPILOT_DIAG_RANGE[0]) or np.any(np.diag(M) > ARDUPILOT_DIAG_RANGE[1]):
        notes.append("diagonals outside (0.2, 5), the range ArduPilot's own calibrator accepts")
    s = _suffix(instance)
    params = {}
    for k, axis in enumerate("XYZ"):
        params[f"COMPASS_OFS{s}_{axis}"] = float(ofs[k])
    for k, axis in enumerate("XYZ"):
        params[f"COMPASS_DIA{s}_{axis}"] = float(M[k, k])
    for (i, j), axis in zip(((0, 1), (0, 2), (1, 2)), "XYZ"):
        params[f"COMPASS_ODI{s}_{axis}"] = float(M[i, j])
    params[f"COMPASS_SCALE{s}"] = scale
    return params, notes


def px4_params(exp: MagExport, instance: int = 0) -> dict[str, float]:
    """CAL_MAG<n>_{X,Y,Z}{OFF,SCALE,ODIAG}."""
    if not 0 <= instance <= 3:
        raise ExportError(f"PX4 has magnetometer calibrations 0-3, not {instance}")
    p = f"CAL_MAG{instance}_"
    params = {}
    for k, axis in enumerate("XYZ"):
        params[f"{p}{axis}OFF"] = float(exp.offset[k])
    for k, axis in enumerate("XYZ"):
        params[f"{p}{axis}SCALE"] = float(exp.W[k, k])
    for (i, j), axis in zip(((0, 1), (0, 2), (1, 2)), "XYZ"):
        params[f"{p}{axis}ODIAG"] = float(exp.W[i, j])
    return params


def _matrix(diag, offdiag) -> np.ndarray:
    (dx, dy, dz), (oxy, oxz, oyz) = diag, offdiag
    return np.array([[dx, oxy, oxz], [oxy, dy, oyz], [oxz, oyz, dz]], float)


def apply_ardupilot(params: dict[str, float], raw_mgauss: np.ndarray, instance: int = 0) -> np.ndarray:
    """ArduPilot's ``correct_field`` (without motor compensation): milligauss in, milligauss out."""
    s = _suffix(instance)
    ofs = np.array([params[f"COMPASS_OFS{s}_{a}"] for a in "XYZ"])
    dia = [params[f"COMPASS_DIA{s}_{a}"] for a in "XYZ"]
    if not any(dia):
        dia = [1.0, 1.0, 1.0]  # as correct_field: all-zero diagonals mean identity
    M = _matrix(dia, [params[f"COMPASS_ODI{s}_{a}"] for a in "XYZ"])
    scale = params.get(f"COMPASS_SCALE{s}", 0.0)
    mag = np.asarray(raw_mgauss, float) + ofs
    if ARDUPILOT_SCALE_RANGE[0] <= scale <= ARDUPILOT_SCALE_RANGE[1]:
        mag = mag * scale
    return mag @ M.T


def apply_px4(params: dict[str, float], raw_gauss: np.ndarray, instance: int = 0) -> np.ndarray:
    """PX4's ``Magnetometer::Correct`` (rotation none, no power compensation): gauss in, gauss out."""
    p = f"CAL_MAG{instance}_"
    off = np.array([params[f"{p}{a}OFF"] for a in "XYZ"])
    S = _matrix([params[f"{p}{a}SCALE"] for a in "XYZ"], [params[f"{p}{a}ODIAG"] for a in "XYZ"])
    return (np.asarray(raw_gauss, float) - off) @ S.T


def _comment(lines: list[str]) -> str:
    return "".join(f"# {line}\n" if line else "#\n" for line in lines)


def write_ardupilot(path: Path, params: dict[str, float], header: list[str]) -> None:
    """A Mission Planner / MAVProxy parameter file: ``NAME,VALUE`` lines, ``#`` comments."""
    body = "".join(f"{name},{value:.9g}\n" for name, value in params.items())
    Path(path).write_text(_comment(header) + body, encoding="utf-8")


def write_px4(path: Path, params: dict[str, float], header: list[str], vehicle: int = 1, component: int = 1) -> None:
    """A QGroundControl parameter file: tab-separated vehicle id, component id, name, value, type."""
    head = _comment([*header, "", "Vehicle-Id Component-Id Name Value Type"])
    body = "".join(f"{vehicle}\t{component}\t{name}\t{value:.9g}\t{PX4_FLOAT}\n" for name, value in params.items())
    Path(path).write_text(head + body, encoding="utf-8")


def read_params(path: Path) -> dict[str, float]:
    """Parameters of either file format (for checking what was written)."""
    out = {}
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        parts = text.replace(",", " ").split()
        if len(parts) == 2:
            out[parts[0]] = float(parts[1])
        elif len(parts) == 5:
            out[parts[2]] = float(parts[3])
        else:
            raise ValueError(f"{path}: cannot parse the line {line!r}")
    return out
