"""Magnetometer: hard and soft iron from the field's constant norm, alignment to the IMU from the
constant dip angle, and the parameter files ArduPilot and PX4 load.

Calibrated field = ``T_m K_m (raw - b_m)``, of norm 1 or the local field strength: ``T_m``
symmetric with unit diagonal (or general), ``K_m`` diagonal, ``b_m`` the hard iron
(:mod:`.stages.mag_calibration`). With an accelerometer in the same recording, ``R_body_mag``
and the dip angle are estimated jointly with it (:mod:`.stages.mag_alignment`); the exports are
documented in :mod:`calibgraph.exports`. Config: ``configs/magnetometer.yaml`` documents every key.
"""

from __future__ import annotations

import datetime as _dt
import logging
from pathlib import Path
from typing import Literal, Union

import numpy as np
from pydantic import Field, field_validator, model_validator

import calibgraph
from calibgraph.config import FactorEntry, RobustConfig, SolverConfig, Strict, auto_or_positive
from calibgraph.errors import CalibgraphError, ObservabilityError
from calibgraph.exports import (
    GAUSS_PER, ExportError, ardupilot_params, mag_export, px4_params, write_ardupilot, write_px4,
)
from calibgraph.pipelines.base import Context, Pipeline
from calibgraph.pipelines.imu_intrinsics import InputConfig, ReportConfig, StaticConfig
from calibgraph.pipelines.stages.results import mat as _mat, text_table as _table, triad_yaml as _triad_yaml, vec as _vec, write_calibration
from calibgraph.pipelines.stages import mag_alignment, mag_calibration
from calibgraph.pipelines.stages.mag_report import alignment_rows, exports_section, mag_report, parameter_rows
from calibgraph.pipelines.stages.report import write_html

log = logging.getLogger("calibgraph")

MODEL_TEXT = (
    "calibrated field = T K (raw - b): subtract the hard iron b from the raw reading, multiply each axis by "
    "its scale (the diagonal of K), then correct the soft iron's cross-coupling with T; the calibrated field has "
    "the same norm (field_norm) in every orientation. T is symmetric with unit diagonal, [[1, t_xy, t_xz], "
    "[t_xy, 1, t_yz], [t_xz, t_yz, 1]] (or general with unit diagonal, then also mapping the magnetometer's axes "
    "into the body frame). R_body_mag turns the calibrated field into the body frame (the accelerometer's axes, "
    "FRD): field_body = R_body_mag T K (raw - b). sigma holds the 1-sigma uncertainty of each entry."
)

MagUnits = Literal["auto", "gauss", "mgauss", "uT", "nT", "tesla", "counts"]


class FieldStrength(Strict):
    value: float = Field(gt=0)
    units: Literal["gauss", "mgauss", "uT", "nT", "tesla"]

    @field_validator("value")
    @classmethod
    def _finite(cls, value: float) -> float:
        if not np.isfinite(value):
            raise ValueError("must be a finite number")
        return value

    @model_validator(mode="after")
    def _earth(self) -> "FieldStrength":
        gauss = self.value * GAUSS_PER[self.units]
        if not 0.15 <= gauss <= 1.0:
            raise ValueError(f"{self.value:g} {self.units} is {gauss:.4g} gauss; Earth's field is 0.22-0.67 gauss "
                             "(25-65 uT): check the value and its units")
        return self


class MagnetometerConfig(Strict):
    structure: Literal["symmetric", "general"] = "symmetric"
    units: MagUnits = "auto"
    noise_sigma: Union[Literal["auto"], float] = "auto"
    robust: RobustConfig = Field(default_factory=lambda: RobustConfig(kernel="cauchy", k=3.0))
    fallback: Literal["none", "hard_iron"] = "none"
    min_samples: int = Field(200, ge=20)
    block_samples: int = Field(20, ge=1)
    free: list[Literal["T", "K", "b"]] = Field(default_factory=lambda: ["T", "K", "b"])
    factors: list[FactorEntry] = Field(default_factory=list)

    _sigma = field_validator("noise_sigma")(classmethod(lambda cls, v: auto_or_positive(v, "field-norm units per sample")))


class CoverageConfig(Strict):
    cells: int = Field(200, ge=20, le=5000)
    min_share: float = Field(0.25, ge=0, le=1)
    cone_deg: float = Field(45.0, gt=0, le=90)


def _alignment_static() -> StaticConfig:
    return StaticConfig(init_duration=10.0, min_intervals=10)


class AlignmentConfig(Strict):
    enabled: Union[Literal["auto"], bool] = "auto"
    static: StaticConfig = Field(default_factory=_alignment_static)
    accel_calibration: Path | None = None
    max_sigma_deg: float = Field(2.0, gt=0)
    robust: RobustConfig = Field(default_factory=lambda: RobustConfig(kernel="cauchy", k=3.0))


class ExportsConfig(Strict):
    ardupilot: bool = True
    px4: bool = True
    instance: int | None = Field(None, ge=0, le=3)


class MagnetometerPipelineConfig(Strict):
    pipeline: Literal["magnetometer"]
    field_norm: Union[float, FieldStrength] = 1.0
    input: InputConfig = Field(default_factory=InputConfig)
    magnetometer: MagnetometerConfig = Field(default_factory=MagnetometerConfig)
    coverage: CoverageConfig = Field(default_factory=CoverageConfig)
    alignment: AlignmentConfig = Field(default_factory=AlignmentConfig)
    exports: ExportsConfig = Field(default_factory=ExportsConfig)
    solver: SolverConfig = Field(default_factory=SolverConfig)
    report: ReportConfig = Field(default_factory=ReportConfig)

    @field_validator("field_norm", mode="before")
    @classmethod
    def _norm(cls, value):
        if isinstance(value, bool) or (isinstance(value, (int, float)) and not 0 < value < float("inf")):
            raise ValueError("give a number > 0 (the calibrated norm, no unit) or {value, units} (gauss, mgauss, uT, nT, tesla)")
        return value


def _alignment_wanted(ctx: Context) -> bool:
    cfg: MagnetometerPipelineConfig = ctx.config  # type: ignore[assignment]
    if cfg.alignment.enabled is False:
        return False
    return cfg.alignment.enabled is True or "accel" in ctx.dataset.sensors()


class MagCalibrationStage:
    name = "magnetometer calibration"

    def run(self, ctx: Context) -> None:
        cfg: MagnetometerPipelineConfig = ctx.config  # type: ignore[assignment]
        stream = ctx.dataset.get("mag")
        if cfg.magnetometer.structure == "general" and not _alignment_wanted(ctx):
            raise ObservabilityError(
                f"{stream.path}: magnetometer.structure: general needs an accelerometer recorded with the magnetometer "
                "(and alignment.enabled not false): the field's norm fixes T K only up to a rotation, 3 of its 12 terms; "
                "the dip angle against gravity fixes them. Add --input accel=PATH, or use structure: symmetric"
            )
        ctx.results["mag_stream"] = stream
        ctx.results["magnetometer"] = mag_calibration.calibrate(
            stream, field_norm=cfg.field_norm, cfg=cfg.magnetometer, coverage_cfg=cfg.coverage, solver=cfg.solver
        )


class AlignmentStage:
    name = "alignment to the IMU"

    def run(self, ctx: Context) -> None:
        cfg: MagnetometerPipelineConfig = ctx.config  # type: ignore[assignment]
        if not _alignment_wanted(ctx):
            return
        required = cfg.alignment.enabled is True or cfg.magnetometer.structure == "general"
        mag, stream = ctx.results["magnetometer"], ctx.results["mag_stream"]
        try:
            accel = ctx.dataset.get("accel")
            t_mag, t_acc = stream.t[mag.index], accel.t
            if np.array_equal(stream.t, np.arange(stream.count)):
                raise ObservabilityError(
                    f"{stream.path}: the magnetometer samples have no time (a 3-column table: its row numbers stand "
                    "in), so they cannot be matched with the accelerometer's static poses: give a t column"
                )
            overlap = min(t_mag[-1], t_acc[-1]) - max(t_mag[0], t_acc[0])
            if overlap < 0.5 * (t_acc[-1] - t_acc[0]):
                raise ObservabilityError(
                    f"{accel.path}: the accelerometer ({t_acc[0]:.6g}-{t_acc[-1]:.6g} s) and the magnetometer "
                    f"({t_mag[0]:.6g}-{t_mag[-1]:.6g} s) share too little time: they must come from one recording, "
                    "one clock"
                )
            align, joint = mag_alignment.align(mag, stream, accel, cfg=cfg.alignment, mag_cfg=cfg.magnetometer,
                                               solver=cfg.solver, structure=cfg.magnetometer.structure)
        except CalibgraphError as exc:
            if required:
                raise
            note = f"alignment to the IMU skipped: {exc}"
            mag.notes.append(note)
            log.warning("  %s", note)
            return
        ctx.results["accel_stream"] = accel
        ctx.results["magnetometer_alone"] = mag
        ctx.results["magnetometer"] = joint
        ctx.results["alignment"] = align


def _export_header(result, exp, what: str) -> list[str]:
    return [
        f"calibgraph {calibgraph.__version__}: magnetometer calibration for {what}",
        f"created {_dt.datetime.now(_dt.timezone.utc).isoformat(timespec='seconds')}; see calibration.yaml beside this file",
        f"from calibrated = T K (raw - b), |calibrated| = {result.field_norm:g} "
        f"{'(normalised)' if result.field_units == '1' else result.field_units}; raw units: {result.units}",
        f"corrected field norm: {exp.field_gauss:.4g} gauss",
        "record the data with the compass calibration reset (offsets 0, scales 1, off-diagonals 0)",
        *exp.notes,
    ]


class ExportsStage:
    name = "autopilot exports"

    def run(self, ctx: Context) -> None:
        cfg: MagnetometerPipelineConfig = ctx.config  # type: ignore[assignment]
        result = ctx.results["magnetometer"]
        info: dict = {}
        ctx.results["exports"] = info
        if not (cfg.exports.ardupilot or cfg.exports.px4):
            return
        instance = cfg.exports.instance if cfg.exports.instance is not None else ctx.results["mag_stream"].instance
        A = result.T * result.K[None, :]
        try:
            exp = mag_export(A, result.b, result.units, result.field_norm, result.field_units, result.model.structure)
        except ExportError as exc:
            info["skipped"] = str(exc)
            log.warning("  exports not written: %s", exc)
            return
        for note in exp.notes:
            (log.warning if result.model.structure != "symmetric" else log.info)("  exports: %s", note)
        info["rotation_deg"] = exp.rotation_deg
        info["field_gauss"] = exp.field_gauss
        if cfg.exports.ardupilot:
            try:
                params, notes = ardupilot_params(exp, instance)
            except ExportError as exc:
                info["ardupilot"] = {"skipped": str(exc)}
            else:
                for note in notes:
                    log.warning("  ardupilot.parm: %s", note)
                write_ardupilot(ctx.out / "ardupilot.parm", params, _export_header(result, exp, "ArduPilot") + notes)
                info["ardupilot"] = {
                    "file": "ardupilot.parm", "params": params, "notes": exp.notes + notes,
                    "formula": "mgauss: field = [[DIA_X, ODI_X, ODI_Y], [ODI_X, DIA_Y, ODI_Z], [ODI_Y, ODI_Z, DIA_Z]] "
                               "x (COMPASS_SCALE x (raw + COMPASS_OFS)) (AP_Compass_Backend::correct_field)",
                }
        if cfg.exports.px4:
            try:
                params = px4_params(exp, instance)
            except ExportError as exc:
                info["px4"] = {"skipped": str(exc)}
            else:
                write_px4(ctx.out / "px4.params", params, _export_header(result, exp, "PX4")
                          + [f"applies to the magnetometer whose device id is in CAL_MAG{instance}_ID, with CAL_MAG{instance}_ROT 0"])
                info["px4"] = {
                    "file": "px4.params", "params": params, "notes": list(exp.notes),
                    "formula": "gauss: field = [[XSCALE, XODIAG, YODIAG], [XODIAG, YSCALE, ZODIAG], [YODIAG, ZODIAG, ZSCALE]] "
                               "x (raw - OFF) (calibration::Magnetometer::Correct)",
                }


def magnetometer_yaml(result: mag_calibration.MagResult, align: mag_alignment.AlignResult | None,
                      coverage_cfg: CoverageConfig) -> dict:
    calibrated = "1 (normalised field)" if result.field_units == "1" else result.field_units
    data = _triad_yaml(result, result.model.names, result.sigma_T(),
                       {"raw": result.units, "calibrated": calibrated, "K": f"{calibrated} per {result.units}",
                        "b": result.units, "T": "1"})
    data.update({
        "structure": result.model.structure,
        "mode": result.mode,
        "estimation": result.estimation,
        "units_assumption": result.units_note,
        "field_norm": {"value": result.field_norm, "units": result.field_units},
        "residual_rms": result.residual_rms,
        "residual_rms_inliers": result.residual_rms_inliers,
        "residual_rms_initial": result.residual_rms_initial,
        "residual_rms_initial_inliers": result.residual_rms_initial_inliers,
        "residual_rms_raw": result.residual_rms_raw,
        "noise_sigma": result.noise_sigma,
        "variance_factor": result.variance_factor,
        "samples": int(len(result.rows)),
        "outliers": result.outliers,
        "robust": {"kernel": result.kernel.kind, "k": result.kernel.k},
        "coverage": {**result.coverage.describe(), "min_share": coverage_cfg.min_share, "cone_deg": coverage_cfg.cone_deg},
    })
    if align is not None:
        if align.in_T:
            data["R_body_mag"] = _mat(np.eye(3))
            data["R_body_mag_note"] = "identity: the general T maps the magnetometer into the body frame"
        else:
            data["R_body_mag"] = _mat(align.R)
            data["R_body_mag_rpy_deg"] = _vec(align.rpy_deg)
            data["R_body_mag_sigma"] = {
                "rpy_deg": _vec(align.rpy_sigma_deg),
                "rotation_vector_deg": _vec(np.degrees(np.sqrt(np.clip(np.diag(align.cov_R), 0, None)))),
                "covariance_rad2": _mat(align.cov_R),
            }
        data["dip_deg"] = float(align.dip_deg)
        data["dip_sigma_deg"] = float(align.psi_sigma_deg)
        data["alignment"] = {
            "poses": int(len(align.poses.a)),
            "threshold_multiplier": float(align.multiplier),
            "residual_rms_deg": align.residual_rms_deg,
            "residual_rms_deg_before": align.residual_rms_deg_before,
            "variance_factor": float(align.variance_factor),
            "accelerometer": align.accel_source,
            "rpy_convention": "R = Rz(yaw) Ry(pitch) Rx(roll); sigma of R as a rotation vector delta in R exp(delta)",
            "dip": "inclination of the field below the horizontal (the plane normal to gravity), degrees",
        }
    data["solver"] = {"iterations": result.iterations, "converged": bool(result.converged)}
    if result.notes:
        data["notes"] = list(result.notes)
    return data


class CalibrationFileStage:
    name = "calibration.yaml"

    def run(self, ctx: Context) -> None:
        cfg: MagnetometerPipelineConfig = ctx.config  # type: ignore[assignment]
        result, align = ctx.results["magnetometer"], ctx.results.get("alignment")
        exports = ctx.results.get("exports", {})
        write_calibration(
            ctx, MODEL_TEXT,
            "magnetometer (calibrated, the frame in which T is symmetric); body FRD (the accelerometer's axes)",
            {"magnetometer": magnetometer_yaml(result, align, cfg.coverage), "exports": dict(exports)},
        )


class ReportStage:
    name = "report"

    def run(self, ctx: Context) -> None:
        cfg: MagnetometerPipelineConfig = ctx.config  # type: ignore[assignment]
        sections = []
        if cfg.report.plots:
            sections.append(mag_report(ctx.out, ctx.results["mag_stream"], ctx.results["magnetometer"],
                                       ctx.results.get("alignment"), ctx.reference))
        if ctx.results.get("exports"):
            sections.append(exports_section(ctx.results["exports"]))
        ctx.report.extend(sections)
        write_html(ctx.out / "report.html", "Magnetometer", ctx.results["calibration"], ctx.report)


def summary(ctx: Context) -> str:
    """The parameters with their 1-sigma, the alignment, and what was written."""
    result, align = ctx.results["magnetometer"], ctx.results.get("alignment")
    ref = ctx.reference is not None
    lines = _table("magnetometer", parameter_rows(result, ctx.reference), ref)
    units = result.field_units if result.field_units != "1" else "(normalised)"
    lines.append(f"{result.mode}; {len(result.rows)} samples ({result.outliers} beyond 5 sigma); coverage "
                 f"{100 * result.coverage.share:.0f}%; norm residual RMS within 3 sigma {result.residual_rms_inliers:.4g} "
                 f"{units} (the algebraic fit on the same samples {result.residual_rms_initial_inliers:.4g}), every "
                 f"sample {result.residual_rms:.4g} (algebraic fit {result.residual_rms_initial:.4g}); raw units: "
                 f"{result.units}\n")
    if align is not None:
        lines += _table("alignment", alignment_rows(align, ctx.reference), ref)
        lines.append(f"{len(align.poses.a)} static poses; dip spread {align.residual_rms_deg_before:.3f} deg with R = I, "
                     f"{align.residual_rms_deg:.3f} deg after" + ("; T general (holds the rotation)" if align.in_T else "")
                     + (f"; the poses disagree {align.variance_factor:.2f}x their noise's variance, and the sigmas "
                        "are scaled by it (vibration, a drifting hard iron?)" if align.variance_factor > 1.0 else "")
                     + "\n")
    exports = ctx.results.get("exports", {})
    written = [exports[k]["file"] for k in ("ardupilot", "px4") if "file" in exports.get(k, {})]
    if written:
        lines.append("exports: " + ", ".join(written))
    elif exports.get("skipped"):
        lines.append(f"exports: not written ({exports['skipped']})")
    return "\n".join(lines)


PIPELINE = Pipeline(
    name="magnetometer",
    description="magnetometer hard and soft iron, alignment to the IMU, and ArduPilot / PX4 parameter files",
    config_model=MagnetometerPipelineConfig,
    stages=(MagCalibrationStage(), AlignmentStage(), ExportsStage(), CalibrationFileStage(), ReportStage()),
    sensors=("mag", "accel"),
    table_sensor="mag",
    reference_sections=("magnetometer",),
    summary=summary,
)

__all__ = ["PIPELINE", "MagnetometerPipelineConfig"]
