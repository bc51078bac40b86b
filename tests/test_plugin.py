"""A factor plugin installed as a package: listed by ``calibgraph factors``, usable from a config.

The example plugin (tests/plugins/calibgraph_example_plugin) is copied to a temporary folder
(pip builds in the source tree) and installed with ``pip --target`` into another; the commands
then see it only through ``PYTHONPATH``. Nothing is installed into the environment itself.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
PLUGIN_SRC = Path(__file__).resolve().parent / "plugins" / "calibgraph_example_plugin"
IMU_CONFIG = REPO / "configs" / "imu_intrinsics.yaml"
FACTOR = "example.equal_scales"
OUT = "out"


@pytest.fixture(scope="module")
def plugin_env(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """Environment for subprocesses in which the example plugin is installed (PYTHONPATH only)."""
    root = tmp_path_factory.mktemp("plugin")
    src, target = root / "src", root / "site"
    shutil.copytree(PLUGIN_SRC, src, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-index",
         "--disable-pip-version-check", "--quiet", "--target", str(target), str(src)],
        capture_output=True, text=True, timeout=300, cwd=root,
    )
    assert proc.returncode == 0, f"pip install of the example plugin failed:\n{proc.stdout}\n{proc.stderr}"
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(target), *filter(None, [env.get("PYTHONPATH")])])
    return env


@pytest.fixture(scope="module")
def plugin_module():
    """The plugin's module loaded from its source file, for in-process tests."""
    spec = importlib.util.spec_from_file_location("calibgraph_example_plugin", PLUGIN_SRC / "calibgraph_example_plugin.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def write_config(path: Path, factors: list[dict]) -> Path:
    """The repository's imu_intrinsics config for the short session, with extra factors."""
    raw = yaml.safe_load(IMU_CONFIG.read_text())
    raw["static"]["init_duration"] = 10.0
    raw["accelerometer"]["factors"] = factors
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def calibrated_K(run_calibgraph, config: Path, session: Path, cwd: Path, env=None, with_sigma: bool = False):
    proc = run_calibgraph(["run", config, "--input", session / "session.txt", "--out", OUT, "--quiet"], cwd, env)
    assert proc.returncode == 0, proc.stderr
    acc = yaml.safe_load((cwd / OUT / "calibration.yaml").read_text())["accelerometer"]
    K = np.array(acc["K"])
    return (K, np.array(acc["sigma"]["K"])) if with_sigma else K


# ---------------------------------------------------------------------------------------------


def test_factors_lists_plugin(plugin_env, run_calibgraph, tmp_path: Path) -> None:
    proc = run_calibgraph(["factors"], tmp_path, plugin_env)
    assert proc.returncode == 0, proc.stderr
    assert "failed to load" not in proc.stderr and "Warning" not in proc.stderr, proc.stderr
    lines = proc.stdout.splitlines()
    entry = next(i for i, line in enumerate(lines) if line.startswith(FACTOR + " "))
    assert "intrinsics: Vector" in lines[entry] and "[calibgraph_example_plugin]" in lines[entry]
    assert "r_j = (K_j - mean(K)) / sigma" in lines[entry + 1]  # the model's first paragraph
    assert any(line.startswith("triad_norm ") for line in lines) and any(line.startswith("vector_prior ") for line in lines)


def test_factors_json_describes_plugin(plugin_env, run_calibgraph, tmp_path: Path) -> None:
    proc = run_calibgraph(["factors", "--json"], tmp_path, plugin_env)
    assert proc.returncode == 0, proc.stderr
    factors = {f["name"]: f for f in json.loads(proc.stdout)}
    assert {FACTOR, "triad_norm", "vector_prior"} <= set(factors)
    entry = factors[FACTOR]
    assert entry["class"] == "calibgraph_example_plugin.EqualScalesFactor"
    assert [(v["role"], v["kind"]) for v in entry["variables"]] == [("intrinsics", "Vector")]
    assert entry["model"].startswith("Equal axis scales: ``r_j = (K_j - mean(K)) / sigma``")


def test_plugin_is_not_installed_in_the_environment(run_calibgraph, tmp_path: Path) -> None:
    proc = run_calibgraph(["factors", "--json"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert FACTOR not in {f["name"] for f in json.loads(proc.stdout)}


def test_equal_scales_factor_in_a_calibration(plugin_env, run_calibgraph, short_session: Path, tmp_path: Path) -> None:
    truth = np.array(yaml.safe_load((short_session / "truth.yaml").read_text())["accelerometer"]["K"])
    assert np.ptp(truth) / truth.mean() > 0.01  # the simulated scales differ

    plain_dir, equal_dir = tmp_path / "plain", tmp_path / "equal"
    plain_dir.mkdir(), equal_dir.mkdir()
    plain, sigma = calibrated_K(run_calibgraph, write_config(tmp_path / "plain.yaml", []), short_session, plain_dir,
                                with_sigma=True)
    assert np.ptp(plain) / plain.mean() > 0.01, plain
    assert np.all(np.abs(plain - truth) <= 4 * sigma), (plain, sigma, truth)  # within the sigmas the run reports

    config = write_config(tmp_path / "equal.yaml", [{"name": FACTOR, "params": {"sigma": 1.0e-6}}])
    equal = calibrated_K(run_calibgraph, config, short_session, equal_dir, plugin_env)
    assert np.ptp(equal) / equal.mean() < 1e-4, equal
    result = yaml.safe_load((equal_dir / OUT / "calibration.yaml").read_text())
    assert result["config"]["accelerometer"]["factors"][0]["name"] == FACTOR


def _assert_unregistered(proc, cwd: Path, available: list[str]) -> str:
    assert "Traceback" not in proc.stderr and proc.returncode not in (0, 1), proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("calibgraph: error: "), proc.stderr
    line = lines[0]
    assert "not registered" in line and all(name in line for name in available), line
    assert "calibgraph.factors" in line, line  # says how factors get registered
    assert not (cwd / OUT).exists()
    return line


def test_unregistered_factor_lists_available(run_calibgraph, short_session: Path, tmp_path: Path) -> None:
    # Without the plugin on the path its factor is not registered.
    config = write_config(tmp_path / "equal.yaml", [{"name": FACTOR, "params": {"sigma": 1.0e-6}}])
    proc = run_calibgraph(["run", config, "--input", short_session / "session.txt", "--out", OUT, "-q"], tmp_path)
    line = _assert_unregistered(proc, tmp_path, ["triad_norm", "vector_prior"])
    assert f"'{FACTOR}'" in line


def test_misspelt_factor_lists_plugin(plugin_env, run_calibgraph, short_session: Path, tmp_path: Path) -> None:
    config = write_config(tmp_path / "typo.yaml", [{"name": "example.equal_scale", "params": {"sigma": 1.0e-6}}])
    proc = run_calibgraph(["run", config, "--input", short_session / "session.txt", "--out", OUT, "-q"],
                          tmp_path, plugin_env)
    _assert_unregistered(proc, tmp_path, [FACTOR, "triad_norm", "vector_prior"])


# --- the factor itself, in process ---------------------------------------------------------------

NAMES = ("alpha_yz", "alpha_zy", "alpha_zx", "K_x", "K_y", "K_z", "b_x", "b_y", "b_z")


def _factor(module, sigma: float = 0.01, names=NAMES):
    import gtsam
    from calibgraph.factors import Binding

    key = gtsam.symbol("a", 0)
    start = np.zeros(len(names))
    return module.EqualScalesFactor.from_config({"intrinsics": Binding(key, tuple(names), start)}, {"sigma": sigma}), key


def test_jacobian_matches_numerical(plugin_module) -> None:
    factor, _ = _factor(plugin_module)
    rng = np.random.default_rng(1)
    for _ in range(5):
        x = np.concatenate([rng.normal(0, 0.01, 3), 1 + rng.normal(0, 0.05, 3), rng.normal(0, 0.3, 3)])
        r, jac = factor.residuals(x)
        np.testing.assert_allclose(r, (x[3:6] - x[3:6].mean()) / 0.01)
        h = 1e-6
        numerical = np.column_stack([
            (factor.residuals(x + h * e, False)[0] - factor.residuals(x - h * e, False)[0]) / (2 * h) for e in np.eye(9)
        ])
        np.testing.assert_allclose(jac, numerical, rtol=1e-6, atol=1e-6)


def test_gtsam_factor_linearizes_to_the_jacobian(plugin_module) -> None:
    import gtsam

    factor, key = _factor(plugin_module)
    x = np.array([0.001, -0.002, 0.003, 1.02, 0.98, 1.01, 0.2, -0.1, 0.3])
    values = gtsam.Values()
    values.insert(key, x)
    gf = factor.gtsam_factor()
    r, jac = factor.residuals(x)
    A, b = gf.linearize(values).jacobian()
    np.testing.assert_allclose(A, jac, rtol=1e-12)
    np.testing.assert_allclose(b, -r, rtol=1e-12)
    assert gf.error(values) == pytest.approx(0.5 * r @ r)


def test_from_config_refuses_bad_params(plugin_module) -> None:
    from calibgraph.errors import ConfigError

    with pytest.raises(ConfigError, match="K_x, K_y, K_z not free"):
        _factor(plugin_module, names=NAMES[:3] + NAMES[6:])  # free: [T, b]
    for sigma in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="must be > 0"):
            _factor(plugin_module, sigma=sigma)
    from calibgraph.factors import Binding

    factor_cls = plugin_module.EqualScalesFactor
    binding = {"intrinsics": Binding(1, NAMES, np.zeros(9))}
    with pytest.raises(ValueError, match="sigma is required"):
        factor_cls.from_config(binding, {})
    with pytest.raises(ValueError, match="unknown params"):
        factor_cls.from_config(binding, {"sigma": 1.0, "sigmas": 2.0})


def test_the_docs_example_runs_as_written(tmp_path: Path, run_calibgraph, short_session: Path) -> None:
    """docs/writing-a-factor.md's code blocks, as they are: the module and pyproject.toml become a
    package, pip installs it, `calibgraph factors` lists its factor, the page's Jacobian test
    passes, and the page's config entry runs a calibration with it."""
    import re

    doc = (REPO / "docs" / "writing-a-factor.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```(\w+)\n(.*?)```", doc, flags=re.DOTALL)
    module = next(code for lang, code in blocks if lang == "python" and "class EqualScalesFactor" in code)
    test_code = next(code for lang, code in blocks if lang == "python" and "def test_jacobian" in code)
    pyproject = next(code for lang, code in blocks if lang == "toml")
    src, target = tmp_path / "src", tmp_path / "site"
    src.mkdir()
    (src / "calibgraph_example_plugin.py").write_text(module)
    (src / "pyproject.toml").write_text(pyproject)
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-index",
                           "--disable-pip-version-check", "--quiet", "--target", str(target), str(src)],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(target), *filter(None, [os.environ.get("PYTHONPATH")])]))
    listed = run_calibgraph(["factors"], tmp_path, env)
    assert listed.returncode == 0 and FACTOR in listed.stdout and "failed to load" not in listed.stderr, listed.stderr
    ran = subprocess.run([sys.executable, "-c", test_code + "\ntest_jacobian()\n"], capture_output=True, text=True,
                         env=env, cwd=tmp_path, timeout=120)
    assert ran.returncode == 0, ran.stderr
    entry = next(code for lang, code in blocks if lang == "yaml" and "example.equal_scales" in code)
    factors = yaml.safe_load(entry)["accelerometer"]["factors"]
    K = calibrated_K(run_calibgraph, write_config(tmp_path / "doc.yaml", factors), short_session, tmp_path, env)
    assert np.ptp(K) / K.mean() < 1e-4, K
