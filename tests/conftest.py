"""Shared fixtures: the ``calibgraph`` command, the repository's configs and a short simulated session."""

from __future__ import annotations

import logging
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Callable, Mapping, Sequence

import pytest

REPO = Path(__file__).resolve().parents[1]
IMU_CONFIG = REPO / "configs" / "imu_intrinsics.yaml"
SIMULATE_CONFIG = REPO / "configs" / "simulate_imu.yaml"
# A short session (about 50 s) that still gives 14 static intervals; run it with SHORT_RUN.
SHORT_SESSION = ("poses=14", "init_duration=10")
SHORT_RUN = ("--set", "static.init_duration=10")


def _logging_restored():
    """Put the root's level and the ``calibgraph`` logger back as they were: a test or a module's
    fixture that quiets ``calibgraph`` (or runs the CLI in-process, which sets the root's level) must
    not hide the INFO lines a later test in the same worker asserts on."""
    root, ours = logging.getLogger(), logging.getLogger("calibgraph")
    root_level, saved = root.level, (ours.level, ours.propagate, ours.handlers[:])
    yield
    root.setLevel(root_level)  # the root's handlers are pytest's own, added and removed per phase
    ours.setLevel(saved[0])
    ours.propagate = saved[1]
    ours.handlers[:] = saved[2]


_restore_logging_per_module = pytest.fixture(scope="module", autouse=True, name="_restore_logging_per_module")(
    _logging_restored)
_restore_logging_per_test = pytest.fixture(autouse=True, name="_restore_logging_per_test")(_logging_restored)


@pytest.fixture(scope="session")
def calibgraph_exe() -> str:
    """The installed ``calibgraph`` console command."""
    exe = shutil.which("calibgraph") or str(Path(sys.executable).parent / "calibgraph")
    assert Path(exe).is_file(), f"calibgraph command not found (looked on PATH and beside {sys.executable})"
    return exe


@pytest.fixture(scope="session")
def run_calibgraph(calibgraph_exe: str) -> Callable[..., subprocess.CompletedProcess]:
    """``run_calibgraph(args, cwd, env=None)``: run the command (never from the source folder)."""

    def run(args: Sequence[str], cwd: Path, env: Mapping[str, str] | None = None) -> subprocess.CompletedProcess:
        return subprocess.run([calibgraph_exe, *map(str, args)], cwd=cwd, env=env, capture_output=True,
                              text=True, timeout=120)

    return run


@pytest.fixture(scope="session")
def short_session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Folder with a simulated session (session.txt, session.tlog, truth.yaml); treat it as read-only."""
    from calibgraph.simulation.imu import simulate_from_config

    out = tmp_path_factory.mktemp("short") / "session"
    simulate_from_config(SIMULATE_CONFIG, out, list(SHORT_SESSION))
    return out
