"""pxr, h5py, matplotlib and tqdm are imported lazily: the engine, the runner and the CLI import
without them (the GPU machines have no usd-core), and a run that needs one says which."""
import subprocess
import sys
from pathlib import Path

import pytest
from toy import ToyExperiment, quiet

from warpdem.errors import ConfigError
from warpdem.run import run_experiment

ROOT = Path(__file__).resolve().parents[2]
OPTIONAL = ("pxr", "h5py", "matplotlib", "tqdm")


def test_engine_runner_and_cli_import_without_the_optional_packages():
    code = ("import sys\n"
            f"for m in {OPTIONAL!r}: sys.modules[m] = None  # importing it now fails\n"
            "import warpdem, warpdem.run, warpdem.io, warpdem.cli, warpdem.plots, warpdem.io.usd, warpdem.io.hdf5\n"
            f"assert not any(sys.modules.get(m) for m in {OPTIONAL!r})\n"
            "print('ok')\n")
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and p.stdout.strip() == "ok", p.stderr


def test_without_usd_core_a_run_says_so_or_runs_with_no_usd(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "pxr", None)
    with pytest.raises(ConfigError, match="usd-core is not installed.*--no-usd"):
        run_experiment(ToyExperiment(duration=0.005), tmp_path / "a", progress=False, log=quiet)
    r = run_experiment(ToyExperiment(duration=0.005), tmp_path / "b", usd=False, progress=False, log=quiet)
    assert r.status == "complete" and "usd" not in r.files


def test_without_matplotlib_and_tqdm_the_run_completes_without_plots(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    monkeypatch.setitem(sys.modules, "tqdm", None)
    said = []
    r = run_experiment(ToyExperiment(duration=0.005), tmp_path / "a", progress=True, log=said.append)
    assert r.status == "complete" and "plot_forces" not in r.files and "hdf5" in r.files
    assert any("matplotlib is not installed" in m for m in said)


def test_without_h5py_a_run_says_so(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "h5py", None)
    with pytest.raises(ConfigError, match="h5py is not installed"):
        run_experiment(ToyExperiment(duration=0.005), tmp_path / "a", progress=False, log=quiet)
