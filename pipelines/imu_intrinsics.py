"""IMU intrinsics: accelerometer and gyroscope misalignment, scale and bias from a multi-pose
static session, sequentially and then jointly.

Tedaldi, Pretto, Menegatti, "A Robust and Easy to Implement Method for IMU Calibration without
External Equipments", ICRA 2014. Config: ``configs/imu_intrinsics.yaml`` documents every key.
"""

from __future__ import annotations

import logging
from typing import Literal, Union

import numpy as np
from pydantic import Field, field_validator

from calibgraph import noise_prior
from calibgraph.gravity import gravity_uncertainty
from calibgraph.config import (
    FactorEntry, GravityLocation, RobustConfig, SolverConfig, Strict, auto_or_positive, check_gravity, gravity_value,
)
from calibgraph.pipelines.base import Context, Pipeline, ReportSection
from calibgraph.pipelines.stages import accel_calibration, gyro_calibration, imu_joint
from calibgraph.pipelines.stages.imu_export_files import ExportsStage, imu_exports_section, written
from calibgraph.pipelines.stages.results import text_table, triad_yaml, write_calibration
from calibgraph.pipelines.stages.report import (
    accel_report, gyro_parameter_rows, gyro_report, joint_report, parameter_rows, write_html,
)

log = logging.getLogger("calibgraph")

MODEL_TEXT = (
    "calibrated = T K (raw - b): subtract the bias b from the raw reading, multiply each axis by "
    "its scale (the diagonal of K), then correct the axes' misalignment with T. The accelerometer's "
    "T is upper triangular with unit diagonal, [[1, -alpha_yz, alpha_zy], [0, 1, -alpha_zx], [0, 0, 1]]: "
    "its axes define the body frame (FRD). The gyroscope's T is general with unit diagonal (it maps the "
    "gyroscope's axes into that body frame). sigma holds the 1-sigma uncertainty of each entry."
)


class InputConfig(Strict):
    time_scale: float = Field(1.0, gt=0, description="multiply a table's time column by this to get seconds")
    rate_hz: float | None = Field(None, gt=0, description="sample rate of tables without a time column")
    topics: list[str] | None = Field(None, description="ROS bags: the topics to read (null: by message type)")
    start: float = Field(0.0, ge=0, description="s after the recording's first sample: drop what comes before")
    end: float | None = Field(None, gt=0, description="s after the first sample: drop what comes after")
    streams: dict[str, str] = Field(
        default_factory=dict,
        description="sensor -> the stream to use where a log has several: SOURCE[INSTANCE], SOURCE or [INSTANCE], "
                    "e.g. {accel: 'sensor_accel[1]'}; the sensor's other streams are left out")

    @field_validator("streams")
    @classmethod
    def _selectors(cls, value: dict[str, str]) -> dict[str, str]:
        from calibgraph.dataset import SENSORS, parse_selector

        for sensor, selector in value.items():
            if sensor not in SENSORS:
                raise ValueError(f"'{sensor}' is not a sensor; sensors: {', '.join(SENSORS)}")
            parse_selector(selector)
        return value


class StaticConfig(Strict):
    init_duration: float = Field(30.0, gt=0)
    window: float = Field(1.0, gt=0)
    multipliers: list[float] = Field(default_factory=lambda: [2, 3, 4, 5, 6, 7, 8, 9, 10], min_length=1)
    min_intervals: int = Field(12, ge=1)
    min_duration: float = Field(1.0, gt=0)
    samples_per_interval: int | None = Field(100, ge=1)

    @field_validator("multipliers")
    @classmethod
    def _positive(cls, value: list[float]) -> list[float]:
        if any(m <= 0 for m in value):
            raise ValueError("every multiplier must be > 0")
        return value


class AccelerometerConfig(Strict):
    factor: str = "triad_norm"
    residual: Literal["sample", "interval_mean"] = "sample"
    noise_sigma: Union[Literal["auto"], float] = "auto"
    robust: RobustConfig = Field(default_factory=RobustConfig)
    free: list[Literal["T", "K", "b"]] = Field(default_factory=lambda: ["T", "K", "b"])
    factors: list[FactorEntry] = Field(default_factory=list)

    _sigma = field_validator("noise_sigma")(classmethod(lambda cls, v: auto_or_positive(v, "m/s^2 per sample")))


class GyroscopeConfig(Strict):
    calibrate: Union[Literal["auto"], bool] = "auto"
    bias: Literal["estimate", "init_mean"] = "estimate"
    in_pose_motion: Union[Literal["auto"], bool] = Field(
        "auto", description="carry the poses' own motion (a hand's tremor) through the pairs: auto = where the "
                            "poses' rate spreads 1.5x the still start's")
    noise_sigma: Union[Literal["auto"], float] = "auto"
    free: list[Literal["T", "K", "b"]] = Field(default_factory=lambda: ["T", "K", "b"])
    min_pairs: int = Field(8, ge=1)
    factors: list[FactorEntry] = Field(default_factory=list)

    _sigma = field_validator("noise_sigma")(classmethod(lambda cls, v: auto_or_positive(v, "rad/s per sample")))


class JointConfig(Strict):
    enabled: bool = True


class ReportConfig(Strict):
    plots: bool = True


class ImuExportsConfig(Strict):
    ardupilot: bool = True
    px4: bool = True
    kalibr: bool = True
    instance: int | None = Field(None, ge=0, le=3, description="the autopilot's IMU number (null: the stream's)")


class ImuIntrinsicsConfig(Strict):
    pipeline: Literal["imu_intrinsics"]
    gravity: Union[float, GravityLocation] = 9.80665
    gravity_sigma: float | None = Field(
        None, ge=0, le=0.1,
        description="1-sigma of gravity in m/s^2, added to the accelerometer scales' (null: 0.026 for the default "
                    "9.80665, the Earth's range; 0.0004 for a location or another number, normal gravity's error)")
    input: InputConfig = Field(default_factory=InputConfig)
    static: StaticConfig = Field(default_factory=StaticConfig)
    accelerometer: AccelerometerConfig = Field(default_factory=AccelerometerConfig)
    gyroscope: GyroscopeConfig = Field(default_factory=GyroscopeConfig)
    joint: JointConfig = Field(default_factory=JointConfig)
    solver: SolverConfig = Field(default_factory=SolverConfig)
    exports: ImuExportsConfig = Field(default_factory=ImuExportsConfig)
    report: ReportConfig = Field(default_factory=ReportConfig)

    _check_gravity = field_validator("gravity", mode="before")(classmethod(lambda cls, v: check_gravity(v)))


def noise_sigma(ctx: Context, section, sensor: str, stream) -> tuple[object, str]:
    """The per-sample noise sigma of ``sensor`` and where it came from: the config's number; with
    ``--prior noise=`` and ``noise_sigma: auto`` the prior's white noise density at this stream's
    rate, ``sqrt(mean(N_i^2) f)`` (the axes' mean variance: the norm residual sees gravity's
    direction, which turns over the poses); else auto (the initial still period's spread)."""
    name = "accelerometer" if sensor == "accel" else "gyroscope"
    if section.noise_sigma != "auto":
        return section.noise_sigma, f"the config ({name}.noise_sigma)"
    path = ctx.priors.get("noise")
    if path is None:
        return "auto", "the initial still period's spread (noise_sigma: auto)"
    if "noise_prior" not in ctx.results:
        ctx.results["noise_prior"] = noise_prior.load(path, ("accel", "gyro"))
        ctx.dataset.notes.extend(ctx.results["noise_prior"].notes)
    figs = ctx.results["noise_prior"].get(sensor)
    if figs is None:
        return "auto", f"the initial still period's spread (the noise prior {path} has no {sensor})"
    sigma = float(np.sqrt(np.mean(figs.noise_density ** 2) * stream.rate_hz))
    return sigma, (f"{figs.source}: noise density [{', '.join(f'{x:.3g}' for x in figs.noise_density)}] "
                   f"{'m/s^2' if sensor == 'accel' else 'rad/s'}/sqrt(Hz) (x, y, z) at {stream.rate_hz:.4g} Hz")


class AccelerometerStage:
    name = "accelerometer calibration"

    def run(self, ctx: Context) -> None:
        cfg: ImuIntrinsicsConfig = ctx.config  # type: ignore[assignment]
        stream = ctx.dataset.get("accel")
        sigma, ctx.results["accel_noise_source"] = noise_sigma(ctx, cfg.accelerometer, "accel", stream)
        g = gravity_value(cfg.gravity)
        g_sigma, g_source = gravity_uncertainty(g, isinstance(cfg.gravity, GravityLocation), cfg.gravity_sigma)
        ctx.results["accelerometer"] = accel_calibration.calibrate(
            stream, gravity=g, static=cfg.static,
            accel=cfg.accelerometer.model_copy(update={"noise_sigma": sigma}), solver=cfg.solver,
            gravity_sigma=g_sigma, gravity_source=g_source,
        )
        ctx.results["accel_stream"] = stream


class GyroscopeStage:
    name = "gyroscope calibration"

    def run(self, ctx: Context) -> None:
        cfg: ImuIntrinsicsConfig = ctx.config  # type: ignore[assignment]
        wanted = cfg.gyroscope.calibrate
        if wanted is False:
            return
        if "gyro" not in ctx.dataset.sensors():
            if wanted is True:
                ctx.dataset.get("gyro")  # raises the clear error
            log.info("  no gyroscope input: skipped (give --input gyro=PATH, or a 7-column table)")
            return
        ctx.results["gyro_stream"] = ctx.dataset.get("gyro")
        sigma, ctx.results["gyro_noise_source"] = noise_sigma(ctx, cfg.gyroscope, "gyro", ctx.results["gyro_stream"])
        ctx.results["gyroscope"] = gyro_calibration.calibrate(
            ctx.results["gyro_stream"], ctx.results["accel_stream"], ctx.results["accelerometer"],
            static=cfg.static, cfg=cfg.gyroscope.model_copy(update={"noise_sigma": sigma}), solver=cfg.solver,
        )


class JointStage:
    name = "joint refinement"

    def run(self, ctx: Context) -> None:
        cfg: ImuIntrinsicsConfig = ctx.config  # type: ignore[assignment]
        if not cfg.joint.enabled or "gyroscope" not in ctx.results:
            return
        joint = imu_joint.refine(ctx.results["accel_stream"], ctx.results["accelerometer"], ctx.results["gyroscope"],
                                 solver=cfg.solver, extra=(cfg.accelerometer.factors, cfg.gyroscope.factors))
        ctx.results["sequential"] = {"accelerometer": ctx.results["accelerometer"], "gyroscope": ctx.results["gyroscope"]}
        ctx.results["accelerometer"], ctx.results["gyroscope"] = joint.accel, joint.gyro
        ctx.results["joint"] = joint


def _per(units: str) -> str:
    return {"counts": "count"}.get(units, units)


def gyroscope_yaml(result: gyro_calibration.GyroResult, units: str) -> dict:
    data = triad_yaml(result, gyro_calibration.MODEL.names, result.sigma_T(),
                       {"raw": units, "calibrated": "rad/s", "K": f"rad/s per {_per(units)}", "b": units, "T": "1"})
    data.update({
        "residual_rms_deg": result.residual_rms_deg,
        "residual_rms_deg_before": float(np.sqrt(np.mean(result.angles_before_deg**2))),
        "pairs": int(len(result.pairs.begin)),
        "dropped_pairs": list(result.pairs.dropped),
        "noise_sigma": float(result.noise_sigma),
        "variance_factor": float(result.variance_factor),
        "in_pose_motion": {"carried": bool(result.factor_inputs.get("in_pose_carried", False)),
                           "rate_spread_over_still": float(result.factor_inputs.get("in_pose_spread", 1.0))},
        "solver": {"iterations": result.iterations, "converged": bool(result.converged)},
    })
    return data


def accelerometer_yaml(result: accel_calibration.AccelResult, units: str) -> dict:
    data = triad_yaml(result, accel_calibration.MODEL.names, result.sigma_T(),
                       {"raw": units, "calibrated": "m/s^2", "K": f"m/s^2 per {_per(units)}", "b": units, "T": "1"})
    data.update({
        "residual_rms": float(result.residual_rms),
        "residual_rms_before": float(result.residual_rms_before),
        "gravity": {"value": float(result.gravity), "sigma": float(result.gravity_sigma),
                    "source": result.gravity_source,
                    "share_of_K_variance": [round(float(x), 4) for x in result.gravity_share()]},
        "residual": result.residual_mode,
        "noise_sigma": float(result.noise_sigma),
        "variance_factor": float(result.variance_factor),
        "threshold_multiplier": float(result.intervals.multiplier),
        "threshold_choice": "the detection whose parameters' covariance (its poses' variance factor included) "
                            "has the least determinant",
        "sample_variance_factor": float(result.sample_factor),
        "sweep": [
            {"multiplier": e.multiplier, "intervals": e.intervals, "residuals": e.residuals,
             "cost_per_residual": e.cost_per_residual, "rms": e.rms, "variance_factor": e.variance_factor,
             "log_det_covariance": e.log_det, "faces": e.faces}
            for e in result.sweep
        ],
        "solver": {"iterations": result.iterations, "converged": bool(result.converged)},
    })
    return data


class CalibrationFileStage:
    name = "calibration.yaml"

    def run(self, ctx: Context) -> None:
        result = ctx.results["accelerometer"]
        stream = ctx.results["accel_stream"]
        units = stream.units if stream.units != "as recorded" else result.prescale.units
        sensors = {"accelerometer": accelerometer_yaml(result, units)}
        if "accel_noise_source" in ctx.results:
            sensors["accelerometer"]["noise_sigma_source"] = ctx.results["accel_noise_source"]
        gyro_units = None
        if "gyroscope" in ctx.results:
            gyro, gstream = ctx.results["gyroscope"], ctx.results["gyro_stream"]
            gyro_units = gstream.units if gstream.units != "as recorded" else gyro.prescale.units
            sensors["gyroscope"] = gyroscope_yaml(gyro, gyro_units)
            if "gyro_noise_source" in ctx.results:
                sensors["gyroscope"]["noise_sigma_source"] = ctx.results["gyro_noise_source"]
            if "joint" not in ctx.results and "accelerometer" in ctx.results:
                sensors["gyroscope"]["sigma_note"] = SEQUENTIAL_GYRO_SIGMA
        if "joint" in ctx.results:
            joint = ctx.results["joint"]
            seq = ctx.results["sequential"]
            sensors["estimation"] = "joint (one graph over both sensors; the sequential stages gave the start)"
            if joint.differs:
                sensors["sequential"] = {
                    "note": "the sequential results, shown because they differ from the joint ones by more than their sigmas",
                    "differs": joint.differs,
                    "accelerometer": {k: v for k, v in accelerometer_yaml(seq["accelerometer"], units).items()
                                      if k in ("T", "K", "b", "sigma")},
                    "gyroscope": {k: v for k, v in gyroscope_yaml(seq["gyroscope"], gyro_units).items()
                                  if k in ("T", "K", "b", "sigma")},
                    "gyroscope_sigma": SEQUENTIAL_GYRO_SIGMA,
                }
        if "exports" in ctx.results:
            sensors["exports"] = ctx.results["exports"]
        write_calibration(ctx, MODEL_TEXT, "body FRD (the accelerometer's axes), world NED",
                          {"static_intervals": len(result.intervals), **sensors})


# The sequential gyroscope stage takes the accelerometer's calibration as given for the gravity
# directions; its covariance adds that calibration's, carried through the directions to first
# order (over 50 simulated seeds the mean squared error in sigmas was 14.8 against the 12
# parameters' 12 without it, 11.6 with it).
SEQUENTIAL_GYRO_SIGMA = ("the sequential gyroscope's sigma includes the accelerometer calibration's uncertainty, "
                         "carried through the gravity directions to first order; joint.enabled: true gives both "
                         "sensors' sigmas from one graph")


class ReportStage:
    name = "report"

    def run(self, ctx: Context) -> None:
        cfg: ImuIntrinsicsConfig = ctx.config  # type: ignore[assignment]
        if cfg.report.plots:
            ctx.report.append(accel_report(ctx.out, ctx.results["accel_stream"], ctx.results["accelerometer"], ctx.reference))
            if "gyroscope" in ctx.results:
                ctx.report.append(gyro_report(ctx.out, ctx.results["gyro_stream"], ctx.results["accel_stream"],
                                              ctx.results["accelerometer"], ctx.results["gyroscope"], ctx.reference))
            if "joint" in ctx.results:
                ctx.report.append(joint_report(ctx.results["joint"]))
        if ctx.results.get("exports"):
            ctx.report.append(imu_exports_section(ctx.results["exports"]))
        write_html(ctx.out / "report.html", "IMU intrinsics", ctx.results["calibration"], ctx.report)


def gravity_note(accel: accel_calibration.AccelResult) -> str:
    """A line saying so where the gravity value's uncertainty makes most of K's sigma."""
    share = accel.gravity_share()
    if not np.any(share > 0.5):
        return ""
    default = "default" in accel.gravity_source
    hint = ("give gravity: {latitude_deg, height_m} or the local value" if default else
            "a measured local gravity with its gravity_sigma would sharpen it")
    return (f"gravity {accel.gravity:.5f} ± {accel.gravity_sigma:.2g} m/s^2 makes {100 * np.max(share):.0f}% of K's "
            f"variance ({'the default, standard gravity' if default else accel.gravity_source.split(';')[0]}): {hint}")


def summary(ctx: Context) -> str:
    """Tables of the parameters with their 1-sigma (and the reference, if one was given)."""
    accel = ctx.results["accelerometer"]
    ref = ctx.reference is not None
    lines = text_table("accelerometer", parameter_rows(accel, ctx.reference), ref)
    lines.append(f"static intervals: {len(accel.intervals)}   gravity-norm residual RMS: {accel.residual_rms:.4g} m/s^2 "
                 f"(before {accel.residual_rms_before:.4g})")
    note = gravity_note(accel)
    lines.append((note + "\n") if note else "")
    if "gyroscope" in ctx.results:
        gyro, stream = ctx.results["gyroscope"], ctx.results["gyro_stream"]
        units = stream.units if stream.units != "as recorded" else gyro.prescale.units
        lines += text_table("gyroscope", gyro_parameter_rows(gyro, ctx.reference, units), ref)
        lines.append(f"pose pairs: {len(gyro.pairs.begin)}   gravity-direction residual RMS: {gyro.residual_rms_deg:.3f} deg "
                     f"(before {np.sqrt(np.mean(gyro.angles_before_deg ** 2)):.3f})"
                     + ("   estimate: joint" if "joint" in ctx.results else "") + "\n")
    exports = ctx.results.get("exports", {})
    if written(exports):
        lines.append("exports: " + ", ".join(written(exports)))
    elif exports.get("skipped"):
        lines.append(f"exports: not written ({exports['skipped']})")
    return "\n".join(lines)


PIPELINE = Pipeline(
    name="imu_intrinsics",
    description="accelerometer and gyroscope intrinsics from a multi-pose static session (Tedaldi et al., ICRA 2014)",
    config_model=ImuIntrinsicsConfig,
    stages=(AccelerometerStage(), GyroscopeStage(), JointStage(), ExportsStage(), CalibrationFileStage(), ReportStage()),
    sensors=("accel", "gyro"),
    reference_sections=("accelerometer", "gyroscope"),
    summary=summary,
)

__all__ = ["PIPELINE", "ImuIntrinsicsConfig", "ReportSection"]
