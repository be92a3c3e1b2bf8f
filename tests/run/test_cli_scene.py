"""End to end on the default scene (smoke preset), as real processes: ``warpdem run`` writes
every output; a run killed with SIGTERM in the middle leaves files that open, says how to
resume, and ``warpdem resume`` finishes it with results equal to the uninterrupted run."""
import importlib.util
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

h5py = pytest.importorskip("h5py")
scenes = pytest.importorskip("warpdem.scenes")

ROOT = Path(__file__).resolve().parents[2]
ARGS = ["--set", "preset=smoke", "--frame-stride", "100", "--checkpoint-every", "300", "--no-progress"]


def _warpdem(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "warpdem", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return str(tmp_path_factory.mktemp("beds"))  # the settled bed: made by the first run, then loaded


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory, cache):
    out = tmp_path_factory.mktemp("e2e") / "run"
    p = _warpdem("run", scenes.DEFAULT_SCENE, "--out", str(out), "--cache-dir", cache, *ARGS)
    stdout, stderr = p.communicate(timeout=300)
    assert p.returncode == 0, stderr
    return out, stdout


def test_run_writes_every_output_and_says_where(uninterrupted):
    out, stdout = uninterrupted
    assert "demo_hoe: complete" in stdout
    for name in ("trajectory.usd", "results.h5", "forces.csv", "metrics.json", "tool_forces.png",
                 "furrow_profile.png", "run.json"):
        assert (out / name).is_file() and str(out / name) in stdout, name
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["draught_mean_N"] > 0 and "ridge_height_m" in metrics
    with h5py.File(out / "results.h5", "r") as f:
        assert f.attrs["status"] == "complete"
        assert json.loads(f.attrs["config_json"])["name"] == "demo_hoe"
        assert json.loads(f.attrs["experiment_json"])["bed"]["particle_count"] == f["particles/radius"].shape[0]


def test_sigterm_mid_run_then_resume_equals_uninterrupted(tmp_path, uninterrupted, cache):
    out = tmp_path / "run"
    p = _warpdem("run", scenes.DEFAULT_SCENE, "--out", str(out), "--cache-dir", cache, *ARGS)
    deadline = time.monotonic() + 240
    while not list(out.glob("checkpoints/step_*.npz")):  # SIGTERM once the first checkpoint exists
        assert p.poll() is None, p.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.02)
    p.send_signal(signal.SIGTERM)
    stdout, stderr = p.communicate(timeout=120)
    assert p.returncode == 143, stderr
    assert "interrupted by SIGTERM" in stderr and f"Resume with: warpdem resume {out}" in stderr
    with h5py.File(out / "results.h5", "r") as f:  # closed cleanly: opens, says so
        assert f.attrs["status"] == "interrupted"
        steps = f["tools/step_force"].shape[0]
        assert 0 < steps < json.loads((out / "run.json").read_text())["total_steps"]
    if importlib.util.find_spec("pxr") is not None:
        from pxr import Usd

        stage = Usd.Stage.Open(str(out / "trajectory.usd"))
        assert stage.GetEndTimeCode() == steps // 100

    r = _warpdem("resume", str(out), "--no-progress")
    stdout, stderr = r.communicate(timeout=300)
    assert r.returncode == 0, stderr
    assert "resumed from step" in stdout
    ref = uninterrupted[0]
    with h5py.File(ref / "results.h5", "r") as a, h5py.File(out / "results.h5", "r") as b:
        for key in ("tools/step_force", "tools/step_torque", "tools/force", "frames/position", "frames/velocity",
                    "frames/tool_position", "final/position", "final/angular_velocity"):
            assert a[key].shape == b[key].shape and np.array_equal(a[key][()], b[key][()]), key
        assert a.attrs["metrics_json"] == b.attrs["metrics_json"]
    assert (ref / "forces.csv").read_text() == (out / "forces.csv").read_text()

