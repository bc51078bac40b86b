"""Issue 13: the magnetometer's alignment with an accelerometer in raw counts.

The accelerometer reads ``raw = b + (T K)^-1 f`` rounded to integer counts (``T`` upper
unit-triangular, ``K`` 1/415 m/s^2 a count: an MPU-6000 at +-8 g); its ``imu_intrinsics``
calibration.yaml gives ``f = T K (raw - b)`` back, which the alignment must apply before taking
gravity's direction."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from calibgraph.dataset import Stream
from calibgraph.errors import InputError
from calibgraph.pipelines.magnetometer import MagnetometerPipelineConfig
from calibgraph.pipelines.stages.mag_alignment import align
from calibgraph.pipelines.stages.mag_calibration import calibrate
from calibgraph.rotation import log_so3
from calibgraph.simulation.imu import true_triad
from calibgraph.simulation.mag import MagSimulateConfig, simulate_mag_session

ACCEL = true_triad("upper", [0.004, -0.007, 0.011], [1 / 415, 1 / 413, 1 / 417], [33.0, -28.0, 41.0], "accelerometer")


def _align(seed: int, tmp_path: Path, calibrated: bool):
    sim = MagSimulateConfig(seed=seed, motion="poses", poses=20)
    session = simulate_mag_session(sim)
    counts = np.round(ACCEL.raw(session.accel))
    extra = {}
    if calibrated:
        (tmp_path / "imu.yaml").write_text(yaml.safe_dump({"accelerometer": ACCEL.yaml(0.01)}))
        extra = {"alignment": {"accel_calibration": str(tmp_path / "imu.yaml")}}
    cfg = MagnetometerPipelineConfig(pipeline="magnetometer", **extra)
    mag = Stream("mag", 0, session.t, session.mag, "as recorded", "simulated", Path("mag.txt"))
    acc = Stream("accel", 0, session.t, counts, "counts", "simulated", Path("accel.txt"))
    alone = calibrate(mag, field_norm=1.0, cfg=cfg.magnetometer, coverage_cfg=cfg.coverage, solver=cfg.solver)
    result, _ = align(alone, mag, acc, cfg=cfg.alignment, mag_cfg=cfg.magnetometer, solver=cfg.solver)
    return result, sim, session


@pytest.mark.parametrize("seed", [14, 15, 16])
def test_counts_with_their_calibration_recover_R_body_mag_and_the_dip(seed, tmp_path):
    result, sim, session = _align(seed, tmp_path, calibrated=True)
    assert "imu.yaml" in result.accel_source
    d = log_so3(np.array(session.truth["R_body_mag"]).T @ result.R)
    z = np.linalg.solve(np.linalg.cholesky(result.cov_R), d)
    assert np.all(np.abs(z) < 3.0), z
    assert abs(result.dip_deg - sim.dip_deg) < 3.0 * result.psi_sigma_deg, (result.dip_deg, result.psi_sigma_deg)
    # and the counts were not used as they are: gravity's directions agree to the noise
    assert result.residual_rms_deg < 0.05


def test_counts_without_their_calibration_are_refused_in_one_line(tmp_path):
    with pytest.raises(InputError) as info:
        _align(14, tmp_path, calibrated=False)
    text = str(info.value)
    assert "\n" not in text and text.startswith("accel.txt: ")
    assert "raw counts" in text and "alignment.accel_calibration" in text and "imu_intrinsics" in text
