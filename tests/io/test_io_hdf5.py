"""HDF5 results file: attributes, tool series, frames, final state, metrics, bonds, forces.csv."""
import json

import numpy as np
import pytest

h5py = pytest.importorskip("h5py")

from toy import ToyExperiment, quiet  # noqa: E402

import warpdem  # noqa: E402
from warpdem.io import block_means, read_forces_csv  # noqa: E402
from warpdem.run import run_experiment  # noqa: E402

STRIDE, AVG = 25, 4


@pytest.fixture(scope="module")
def toy_run(tmp_path_factory):
    record = {}
    exp = ToyExperiment(record=record, tools=2, bonds=True)
    result = run_experiment(exp, tmp_path_factory.mktemp("h5") / "run", frame_stride=STRIDE, force_average=AVG,
                            checkpoint_every=100, progress=False, log=quiet)
    return exp, record, result


def test_attributes_hold_configuration_version_and_physics(toy_run):
    exp, _, result = toy_run
    model, _, _ = exp.prepare("cpu")
    with h5py.File(result.files["hdf5"], "r") as f:
        a = f.attrs
        assert a["format"] == "warpdem-results/1"
        assert a["warpdem_version"] == warpdem.__version__
        assert a["status"] == "complete"
        assert a["steps_completed"] == result.steps
        assert a["dt_s"] == exp.dt
        assert a["frame_stride"] == STRIDE and a["force_average_steps"] == AVG
        assert json.loads(a["config_json"]) == exp.config
        assert json.loads(a["experiment_json"]) == exp.describe()
        assert json.loads(a["model_json"]) == json.loads(json.dumps(model.describe()))
        assert json.loads(a["options_json"])["frame_stride"] == STRIDE
        assert list(f["tools"].attrs["names"]) == ["blade", "blade1"]


def test_tool_series_every_step_and_block_means(toy_run):
    exp, record, result = toy_run
    s = result.steps
    with h5py.File(result.files["hdf5"], "r") as f:
        t = f["tools"]
        assert t["step_force"].shape == (s, 2, 3) and t["step_torque"].shape == (s, 2, 3)
        expected = np.stack([record[k][2] for k in range(1, s + 1)])  # mesh_force after step k
        np.testing.assert_array_equal(t["step_force"][()], expected)
        np.testing.assert_allclose(t["step_time"][()], np.arange(s) * exp.dt, rtol=1e-9, atol=1e-15)
        assert t["step_force"].compression == "gzip"
        n = s // AVG
        assert t["force"].shape == (n, 2, 3)
        np.testing.assert_allclose(t["force"][0], t["step_force"][:AVG].astype(np.float64).mean(axis=0))
        tm, fm, qm = block_means(t["step_time"][()], t["step_force"][()], t["step_torque"][()], AVG, exp.dt)
        np.testing.assert_array_equal(t["time"][()], tm)
        np.testing.assert_array_equal(t["torque"][()], qm)
        header, rows = read_forces_csv(result.files["forces_csv"])
        assert header[0] == "time_s" and header[1:4] == ["blade_force_x_N", "blade_force_y_N", "blade_force_z_N"]
        assert header[-1] == "blade1_draught_N"
        np.testing.assert_allclose(rows[:, 0], tm, rtol=1e-15)
        np.testing.assert_allclose(rows[:, 1:4], fm[:, 0], rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(rows[:, 7], -fm[:, 0, 0], rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(rows[:, 8:11], fm[:, 1], rtol=1e-8, atol=1e-12)


def test_frames_are_chunked_uncompressed_by_default_and_equal_the_solver_state(toy_run):
    exp, record, result = toy_run
    frames = result.steps // STRIDE + 1
    with h5py.File(result.files["hdf5"], "r") as f:
        fr = f["frames"]
        n = len(record[0][0])
        np.testing.assert_array_equal(fr["step"][()], np.arange(frames) * STRIDE)
        for key in ("position", "velocity", "angular_velocity"):
            d = fr[key]
            assert d.shape == (frames, n, 3)
            assert d.chunks == (1, n, 3) and d.compression is None and not d.shuffle  # default "none"
        assert fr.attrs["frame_compression"] == "none"
        for k in range(frames):
            np.testing.assert_array_equal(fr["position"][k], record[k * STRIDE][0])
            np.testing.assert_array_equal(fr["velocity"][k], record[k * STRIDE][1])
        np.testing.assert_allclose(fr["tool_position"][:, 0, 0], -0.006 + 0.5 * fr["time"][()], atol=1e-6)
        np.testing.assert_allclose(fr["tool_orientation"][:, :, 3], 1.0)
        np.testing.assert_array_equal(f["final/position"][()], record[result.steps][0])
        assert f["particles/radius"].shape == (n,) and set(np.unique(f["particles/tag"][()])) == {1, 2}
        assert f["tools/mesh0/vertices"].shape == (8, 3) and f["tools/mesh0/indices"].shape == (12, 3)


def test_bond_breakage_counts_per_frame(toy_run):
    exp, _, result = toy_run
    model, state, solver = exp.prepare("cpu")
    with h5py.File(result.files["hdf5"], "r") as f:
        d = f["frames/bonds_broken"]
        assert d.attrs["bonds_total"] == state.bond_total > 0
        broken = d[()]
        assert broken[0] == 0 and broken[-1] > 0 and np.all(np.diff(broken) >= 0)  # the tool breaks bonds
    assert result.metrics["broken_bond_fraction"] == pytest.approx(
        json.loads((result.out_dir / "metrics.json").read_text())["broken_bond_fraction"])
    assert 0.0 < result.metrics["broken_bond_fraction"] <= 1.0


def test_metrics_in_hdf5_and_metrics_json_agree(toy_run):
    exp, _, result = toy_run
    metrics = json.loads(result.files["metrics_json"].read_text())
    assert result.metrics_error is None
    for key in ("draught_mean_N", "vertical_force_mean_N", "ridge_height_m", "loosened_area_m2",
                "blade1_draught_mean_N", "broken_bond_fraction"):
        assert key in metrics
    with h5py.File(result.files["hdf5"], "r") as f:
        assert json.loads(f.attrs["metrics_json"]) == metrics
        for k, v in metrics.items():
            assert f["metrics"].attrs[k] == pytest.approx(np.nan if v is None else v, nan_ok=True)


def test_no_bond_dataset_without_bonds(tmp_path):
    result = run_experiment(ToyExperiment(duration=0.005), tmp_path / "run", progress=False, log=quiet, usd=False)
    with h5py.File(result.files["hdf5"], "r") as f:
        assert "bonds_broken" not in f["frames"]
    assert "usd" not in result.files and not (tmp_path / "run" / "trajectory.usd").exists()
