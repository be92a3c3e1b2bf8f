"""The frames' HDF5 filter: every filter reads back bit for bit (new and resumed runs), the file
names its filter, and a filter that cannot be used is refused before the run."""
import json

import pytest

h5py = pytest.importorskip("h5py")

from toy import ToyExperiment, quiet  # noqa: E402

import warpdem.io.hdf5 as hdf5  # noqa: E402
from warpdem.cli import main  # noqa: E402
from warpdem.errors import ConfigError  # noqa: E402
from warpdem.io import read_pass  # noqa: E402
from warpdem.run import RunInterrupted, resume, run_experiment  # noqa: E402

STRIDE = 20
OPTS = dict(frame_stride=STRIDE, checkpoint_every=100, force_average=8, usd=False, progress=False, log=quiet)
FILTERS = hdf5.available_frame_compressions()
PARTICLE_ARRAYS = ("position", "velocity", "angular_velocity")


def _frames(path):
    with h5py.File(path, "r") as f:
        return {k: d[()] for k, d in f["frames"].items()}, f["frames"].attrs["frame_compression"]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted run with unfiltered frames, and the solver state after every step."""
    record = {}
    result = run_experiment(ToyExperiment(record=record), tmp_path_factory.mktemp("ref") / "run",
                            frame_compression="none", **OPTS)
    return result, record


def test_the_built_in_filters_are_always_available():
    assert FILTERS[:3] == ("none", "lzf", "gzip")
    assert hdf5.FRAME_COMPRESSION.choices == ("none", "lzf", "gzip", "blosc2-lz4", "zstd")
    assert hdf5.FRAME_COMPRESSION.default in ("none", "lzf", "gzip")  # needs no optional dependency


@pytest.mark.parametrize("name", FILTERS)
def test_frames_read_back_identical_with_every_filter(tmp_path, reference, name):
    ref, record = reference
    result = run_experiment(ToyExperiment(), tmp_path / "run", frame_compression=name, **OPTS)
    frames, attr = _frames(result.files["hdf5"])
    assert attr == name
    want, _ = _frames(ref.files["hdf5"])
    assert sorted(frames) == sorted(want)
    for k in want:
        assert frames[k].dtype == want[k].dtype and frames[k].tobytes() == want[k].tobytes(), k
    for i in range(len(frames["step"])):
        assert frames["position"][i].tobytes() == record[i * STRIDE][0].tobytes()
        assert frames["velocity"][i].tobytes() == record[i * STRIDE][1].tobytes()
    with h5py.File(result.files["hdf5"], "r") as f:
        d = f["frames/position"]
        assert d.compression == {"none": None, "lzf": "lzf", "gzip": "gzip"}.get(name, d.compression)
        assert json.loads(f.attrs["options_json"])["frame_compression"] == name
    assert json.loads((result.out_dir / "run.json").read_text())["options"]["frame_compression"] == name
    p = read_pass(result.files["hdf5"], before_frame=0, after_frame=len(frames["step"]) - 1)
    assert p.before.tobytes() == want["position"][0].tobytes()
    assert p.after.tobytes() == want["position"][-1].tobytes()
    assert result.files["metrics_json"].read_text() == ref.files["metrics_json"].read_text()


@pytest.mark.parametrize("name", FILTERS)
def test_a_resumed_run_keeps_its_filter_and_its_frames(tmp_path, reference, name):
    ref, _ = reference
    out = tmp_path / "run"
    with pytest.raises(RunInterrupted):
        run_experiment(ToyExperiment(interrupt_at=150), out, frame_compression=name, **OPTS)
    resumed = resume(out, experiment=ToyExperiment(), progress=False, log=quiet)
    assert resumed.status == "complete" and resumed.resumed_from_step == 150
    frames, attr = _frames(resumed.files["hdf5"])
    assert attr == name
    want, _ = _frames(ref.files["hdf5"])
    assert sorted(frames) == sorted(want)
    for k in want:
        assert frames[k].tobytes() == want[k].tobytes(), k
    assert json.loads((out / "run.json").read_text())["options"]["frame_compression"] == name
    assert resumed.files["forces_csv"].read_text() == ref.files["forces_csv"].read_text()


@pytest.mark.parametrize("bad", ["bzip2", "GZIP", 4, None])
def test_a_bad_filter_is_refused_before_the_run_naming_key_value_and_choices(tmp_path, bad):
    out = tmp_path / "run"
    with pytest.raises(ConfigError) as e:
        run_experiment(ToyExperiment(), out, frame_compression=bad, **OPTS)
    msg = str(e.value)
    assert msg.startswith(f"frame_compression = {bad!r}")
    for c in ("none", "lzf", "gzip", "blosc2-lz4", "zstd"):
        assert repr(c) in msg
    assert not out.exists()  # refused before the output folder was made


@pytest.mark.parametrize("name", hdf5.PLUGIN_FILTERS)
def test_a_plugin_filter_without_hdf5plugin_is_refused_before_the_run(tmp_path, monkeypatch, name):
    monkeypatch.setattr(hdf5, "_hdf5plugin", lambda: None)
    assert hdf5.available_frame_compressions() == ("none", "lzf", "gzip")
    out = tmp_path / "run"
    with pytest.raises(ConfigError) as e:
        run_experiment(ToyExperiment(), out, frame_compression=name, **OPTS)
    msg = str(e.value)
    assert msg.startswith(f"frame_compression = {name!r}") and "hdf5plugin" in msg
    assert "'none', 'lzf', 'gzip'" in msg
    assert not out.exists()


def test_resume_refuses_a_recorded_plugin_filter_without_hdf5plugin(tmp_path, monkeypatch):
    pytest.importorskip("hdf5plugin")
    out = tmp_path / "run"
    with pytest.raises(RunInterrupted):
        run_experiment(ToyExperiment(interrupt_at=150), out, frame_compression="zstd", **OPTS)
    monkeypatch.setattr(hdf5, "_hdf5plugin", lambda: None)
    with pytest.raises(ConfigError, match=r"options.frame_compression = 'zstd': needs hdf5plugin"):
        resume(out, experiment=ToyExperiment(), progress=False, log=quiet)
    with pytest.raises(ConfigError, match="hdf5plugin"):  # reading the frames says what is missing too
        read_pass(out / "results.h5")


def test_the_command_line_refuses_an_unknown_filter(capsys):
    with pytest.raises(SystemExit) as e:
        main(["demo", "--frame-compression", "bzip2"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "--frame-compression" in err and "bzip2" in err and "'gzip'" in err


_FRESH_READER = """
import sys, h5py
path = sys.argv[1]
try:
    with h5py.File(path, "r") as f:
        f["frames/position"][()]
    plain = "read"
except OSError:
    plain = "refused"
assert "hdf5plugin" not in sys.modules
from warpdem.io.hdf5 import read_pass
p = read_pass(path)
print(plain, "hdf5plugin" in sys.modules, p.before.shape[0])
"""


@pytest.mark.parametrize("name", FILTERS)
def test_a_fresh_interpreter_reads_the_frames(tmp_path, reference, name):
    """Built-in filters open with plain h5py; the reader imports hdf5plugin for the others."""
    import subprocess
    import sys
    from pathlib import Path

    result = run_experiment(ToyExperiment(duration=0.005), tmp_path / "run", frame_compression=name, **OPTS)
    root = Path(hdf5.__file__).resolve().parents[2]
    done = subprocess.run([sys.executable, "-c", _FRESH_READER, str(result.files["hdf5"])], capture_output=True,
                          text=True, env={"PYTHONPATH": str(root), "PATH": ""}, check=True)
    plain, plugin, n = done.stdout.split()
    builtin = name in ("none", "lzf", "gzip")
    assert plain == ("read" if builtin else "refused")
    assert plugin == str(not builtin)
    assert int(n) == len(reference[1][0][0])
