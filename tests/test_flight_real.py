"""calibgraph run flight on real logs others recorded (tests/data, with their sources)."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from calibgraph.rotation import log_so3

from calibgraph.runner import InputSpec, run
from helpers import DATA

PX4_LIDAR = DATA / "px4" / "esc_status_log.ulg"  # Auterion px4-ulog-rs fixture, MIT: a 44 s flight
HUSKY = DATA / "ros_husky_navsat" / "test1.bag"  # robot_localization's test bag, BSD-3-Clause


@pytest.fixture(scope="module")
def px4(tmp_path_factory):
    logging.getLogger("calibgraph").setLevel(logging.WARNING)
    return run("flight", [InputSpec(PX4_LIDAR)], tmp_path_factory.mktemp("px4") / "out", ["report.plots=false"])


def test_px4_track_agrees_with_the_autopilot(px4):
    """PX4's own EKF (vehicle_local_position) against our track after the mean offset: within 1 m
    horizontally and 0.5 m vertically."""
    f = px4.results["flight"]
    assert f["converged"]
    ref = f["reference"]
    assert ref["source"].startswith("vehicle_local_position") and ref["keyframes_compared"] > 300
    assert ref["horizontal_rms_m"] < 1.0 and ref["vertical_rms_m"] < 0.5, ref


def test_px4_says_what_it_could_not_observe(px4):
    """A 44 s flight logged at 10 Hz: the lever arm is not determined (held, with the reason),
    the slow IMU is named, and the start attitude comes from the autopilot's estimate."""
    f = px4.results["flight"]
    g = f["gps"]
    assert not any(g["lever_arm_estimated"]) and "not observable" in g["lever_arm_note"]
    assert g["lever_arm"] == [0.0, 0.0, 0.0] and g["lever_arm_sigma"] == [0.5, 0.5, 0.5]
    assert abs(g["time_offset_s"]) < 3 * g["time_offset_sigma_s"] + 0.05  # the autopilot times its GPS well
    assert "vehicle_attitude" in f["initialisation"]["yaw_from"]
    assert any("IMU logged at 10 Hz" in n for n in px4.dataset.notes)
    assert f["imu"]["rate_hz"] == pytest.approx(9.6, abs=0.5)
    # the receiver says 0.45 m horizontally; the fixes scatter far less about the track
    assert g["residual_rms_m"][0] < 0.45


def test_px4_lidar_and_barometer_agree_after_calibration(px4):
    """The flight's downward lidar, barometer and magnetometer in the same graph: the barometer's
    height (its bias removed) against the lidar's height above the ground is a line of slope 1
    within 5 %, and the fits are at their sensors' noise."""
    f = px4.results["flight"]
    rng, baro, mag = f["range"], f["baro"], f["mag"]
    assert rng["valid"] > 300 and rng["residual_rms_m"] < 0.1  # lidar-lite class: a few cm
    # 44 s of gentle flight leave the lidar's horizontal lever arm undetermined (held, with the
    # reason) and its vertical one is the ground's height (held by design): all at the prior
    assert rng["lever_arm_estimated"] == [False, False, False] and rng["lever_arm_sigma"] == [0.2, 0.2, 0.2]
    assert "x, y not observable" in rng["lever_arm_note"] and "one unknown" in rng["lever_arm_note"]
    assert rng["offset_sigma_m"] < 0.5 and rng["offset_m"] > 0  # the ground below the take-off point
    rel = f["height_agreement"]["range_vs_baro"]
    assert abs(rel["slope"] - 1.0) < 0.05, rel
    assert rel["residual_rms_m"] < 1.5 * baro["sigma_m"], (rel, baro)
    assert baro["residual_rms_m"] < 1.5 * baro["sigma_m"] and baro["bias_sigma_m"] < 0.5
    # PX4's vehicle_magnetometer is calibrated and rotated into the body: the in-flight hard iron
    # is small and the rotation close to identity
    assert np.abs(mag["b"]).max() < 0.05 and np.abs(mag["R_body_mag_rpy_deg"]).max() < 10
    assert max(mag["residual_rms"]) < 2 * mag["sigma"]
    share = f["information"]["height_share"]
    assert share["range"] > share["baro"] and share["range"] > share["gps"]


def test_px4_height_sensors_tighten_the_vertical_track(px4, tmp_path):
    """Without the barometer and the lidar the track's height follows the receiver's (0.75 m) alone:
    with them it agrees with the autopilot's own estimate better."""
    logging.getLogger("calibgraph").setLevel(logging.WARNING)
    bare = run("flight", [InputSpec(PX4_LIDAR)], tmp_path / "bare",
               ["report.plots=false", "baro.use=false", "range.use=false", "mag.use=false"])
    assert "range" not in bare.results["flight"] and "baro" not in bare.results["flight"]
    with_sensors = px4.results["flight"]["reference"]["vertical_rms_m"]
    without = bare.results["flight"]["reference"]["vertical_rms_m"]
    assert with_sensors < 0.7 * without, (with_sensors, without)


def test_husky_odometer_rotation(tmp_path):
    """A Clearpath Husky with its IMU mounted on its side: the odometer's frame is found in the
    IMU's (the robot's forward axis is the IMU's z axis), the wheel speeds fit the track, and two
    stretches of the run give the same rotation within 10 degrees. (The first 100 s, while the
    receiver's altitude still wanders by metres, pull the mount's pitch further: see the closing
    note of the flight-graph issue.)"""
    logging.getLogger("calibgraph").setLevel(logging.WARNING)
    rots = []
    for i, (start, end) in enumerate(((150, 250), (250, 390))):
        ctx = run("flight", [InputSpec(HUSKY)], tmp_path / f"h{i}", ["report.plots=false", f"input.start={start}",
                                                                      f"input.end={end}"])
        odo = ctx.results["flight"]["odometry"]
        assert odo["samples"] > 900 and max(odo["residual_rms_m_s"]) < 0.1
        assert all(0 < s < 10 for s in odo["R_sigma_deg"])
        rots.append(np.array(odo["R_body_odom"]))
    assert np.degrees(np.linalg.norm(log_so3(rots[0].T @ rots[1]))) < 10.0
    assert all(abs(R[2, 0]) > 0.9 for R in rots)  # odometer forward = the IMU's z axis
