"""Command line: exit codes and one-line messages for each bad input; info; run/resume wiring."""
import json
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import one_line_error
from toy import ToyExperiment

import warpdem.cli as cli

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def toy_scene(tmp_path, monkeypatch):
    """``warpdem run toy.toml`` runs the tiny ToyExperiment (the loader is tested elsewhere)."""
    scene = tmp_path / "toy.toml"
    scene.write_text("# stands for the toy experiment\n")
    monkeypatch.setattr(cli, "_load_scene", lambda path, overrides: ToyExperiment(duration=0.005))
    return str(scene)


def test_info_prints_warp_version_and_devices(capsys):
    assert cli.main(["info"]) == 0
    out = capsys.readouterr().out
    import warp as wp

    assert f"warp-lang {wp.__version__}" in out and "cpu" in out


def test_missing_scene_file(capsys, tmp_path):
    line = one_line_error(capsys, cli.main(["run", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")]))
    assert "nope.toml" in line and "not found" in line


@pytest.mark.parametrize("device", ["cuda:7", "GPU0", "cpu:1"], ids=["cuda7", "unknown-name", "cpu1"])
def test_device_that_does_not_exist(capsys, toy_scene, tmp_path, device):
    line = one_line_error(capsys, cli.main(["run", toy_scene, "--device", device, "--out", str(tmp_path / "o")]))
    assert repr(device) in line and "not available" in line and "cpu" in line


def test_output_directory_not_writable(capsys, toy_scene, tmp_path):
    (tmp_path / "a_file").write_text("")
    line = one_line_error(capsys, cli.main(["run", toy_scene, "--out", str(tmp_path / "a_file" / "out")]))
    assert "output directory" in line and "not writable" in line


def test_output_directory_that_is_a_file(capsys, toy_scene, tmp_path):
    (tmp_path / "a_file").write_text("")
    line = one_line_error(capsys, cli.main(["run", toy_scene, "--out", str(tmp_path / "a_file")]))
    assert "not a directory" in line


def test_malformed_override(capsys, tmp_path):
    scene = tmp_path / "s.toml"
    scene.write_text("")
    line = one_line_error(capsys, cli.main(["run", str(scene), "--set", "speed", "--out", str(tmp_path / "o")]))
    assert "--set 'speed'" in line and "KEY=VALUE" in line


def test_bad_key_in_a_real_scene(capsys, tmp_path):
    scenes = pytest.importorskip("warpdem.scenes")
    rc = cli.main(["run", scenes.DEFAULT_SCENE, "--set", "opener.no_such_key=1", "--out", str(tmp_path / "o")])
    line = one_line_error(capsys, rc)
    assert "opener.no_such_key" in line


def test_bad_option_value(capsys, toy_scene, tmp_path):
    line = one_line_error(capsys, cli.main(["run", toy_scene, "--frame-stride", "0", "--out", str(tmp_path / "o")]))
    assert "frame_stride" in line


def test_run_then_rerun_and_resume_messages(capsys, toy_scene, tmp_path):
    out = tmp_path / "o"
    assert cli.main(["run", toy_scene, "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    for name in ("results.h5", "trajectory.usd", "forces.csv", "metrics.json", "tool_forces.png", "run.json"):
        assert str(out / name) in text and (out / name).is_file()
    assert json.loads((out / "run.json").read_text())["status"] == "complete"
    line = one_line_error(capsys, cli.main(["run", toy_scene, "--out", str(out)]))
    assert "already holds a run" in line and "--overwrite" in line and "warpdem resume" in line
    assert cli.main(["run", toy_scene, "--out", str(out), "--overwrite", "--no-progress", "--no-usd"]) == 0
    assert not (out / "trajectory.usd").exists()
    capsys.readouterr()
    assert "already complete" in one_line_error(capsys, cli.main(["resume", str(out)]))
    assert "no such directory" in one_line_error(capsys, cli.main(["resume", str(tmp_path / "none")]))
    assert "holds no warpdem run" in one_line_error(capsys, cli.main(["resume", str(tmp_path)]))


def test_traceback_on_request(toy_scene, tmp_path):
    from warpdem.errors import ConfigError

    with pytest.raises(ConfigError):
        cli.main(["--traceback", "run", toy_scene, "--device", "cuda:7", "--out", str(tmp_path / "o")])
    with pytest.raises(ConfigError):
        cli.main(["run", "--traceback", toy_scene, "--device", "cuda:7", "--out", str(tmp_path / "o")])


def test_a_real_process_prints_one_line_and_no_traceback(tmp_path):
    p = subprocess.run([sys.executable, "-m", "warpdem", "run", str(tmp_path / "missing.toml")], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    lines = [ln for ln in p.stderr.splitlines() if not ln.startswith("Warp CUDA warning")]
    assert lines == [f"warpdem: error: scene file {str(tmp_path / 'missing.toml')!r}: not found"], p.stderr


def test_a_signal_outside_the_loop_exits_with_128_plus_its_number(capsys, toy_scene, tmp_path, monkeypatch):
    import signal

    def stopped(_args):
        raise KeyboardInterrupt(int(signal.SIGTERM))  # what SignalGuard raises outside the loop

    monkeypatch.setattr(cli, "_run", stopped)  # main's parser binds cli._run when it is built
    assert cli.main(["run", toy_scene, "--out", str(tmp_path / "o")]) == 143
    assert "warpdem: interrupted" in capsys.readouterr().err
