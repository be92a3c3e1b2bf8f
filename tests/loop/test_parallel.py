"""The trace's signatures on Dask (warpdem/loop/parallel.py): the checks of ``workers`` and
``scheduler`` before anything runs, the error without dask.distributed, the command line's
options, and the real simulation of the small quasi-2D bin (tests/loop/tiny_bin.toml, about 830
particles): two workers give the signatures and the ranking of one after another, bit for bit.
tests/loop/test_loop.py's stand-in response is patched into this process only and cannot reach
a worker, so the parallel path runs real runs here."""
import dataclasses
import importlib
import json
import time
from pathlib import Path

import numpy as np
import pytest
from undeclared import CONDITIONS, make_data, measured_csv

from warpdem.cli import main
from warpdem.errors import ConfigError
from warpdem.loop import CANDIDATES, Candidate
from warpdem.loop.parallel import check_workers, map_pairs
from warpdem.params import DIMENSIONLESS, Parameter
from warpdem.validation import load_measured
from warpdem.validation.validate import ValidationResult

trace_module = importlib.import_module("warpdem.loop.trace")
loop_module = importlib.import_module("warpdem.loop.loop")
execute_module = importlib.import_module("warpdem.sweep.execute")


def _csv(folder: Path) -> Path:
    return measured_csv(folder, CONDITIONS[:2])


@pytest.fixture
def nothing_runs(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("a run started")
    monkeypatch.setattr(trace_module, "validate", refuse)


@pytest.mark.parametrize("bad", [0, -2, 1.5, True, "2"])
def test_bad_workers_are_refused_before_anything_runs(nothing_runs, tmp_path, bad):
    data = load_measured(_csv(tmp_path))
    with pytest.raises(ConfigError, match=r"workers = .*must be a whole number >= 1"):
        trace_module.trace(data, ["soil_tool_friction"], scene_set="paper", out_dir=tmp_path / "out", workers=bad)
    with pytest.raises(ConfigError, match=r"workers = "):
        loop_module.close_loop(data, ["soil_tool_friction"], scene_set="paper", out_dir=tmp_path / "out",
                               workers=bad, calibrate_best=False, write_report=False)


def test_a_bad_scheduler_is_refused_before_anything_runs(nothing_runs, tmp_path):
    data = load_measured(_csv(tmp_path))
    with pytest.raises(ConfigError, match=r"scheduler = ''"):
        trace_module.trace(data, ["soil_tool_friction"], scene_set="paper", out_dir=tmp_path / "out", scheduler="")


def test_without_dask_a_clear_error_before_anything_runs(nothing_runs, tmp_path, monkeypatch):
    monkeypatch.setattr(execute_module, "_has_dask", lambda: False)
    data = load_measured(_csv(tmp_path))
    with pytest.raises(ConfigError, match=r"workers = 2: .*dask.distributed .*pip install 'warpdem\[sweep\]'"):
        trace_module.trace(data, ["soil_tool_friction"], scene_set="paper", out_dir=tmp_path / "out", workers=2)
    with pytest.raises(ConfigError, match=r"scheduler = 'tcp://127.0.0.1:8786': .*warpdem\[sweep\]"):
        trace_module.trace(data, ["soil_tool_friction"], scene_set="paper", out_dir=tmp_path / "out",
                           scheduler="tcp://127.0.0.1:8786")
    assert check_workers(None, None) is False and check_workers(1, None) is False  # one after another: no dask


def test_the_command_line_passes_workers_and_scheduler(tmp_path, monkeypatch, capsys):
    got = {}

    class Done:
        def summary(self):
            return "done"

    def fake_close_loop(data, names, **kw):
        got.update(kw)
        return Done()
    monkeypatch.setattr(loop_module, "close_loop", fake_close_loop)
    path = _csv(tmp_path)
    assert main(["loop", str(path), "--workers", "3", "--scheduler", "sched.json"]) == 0
    assert got["workers"] == 3 and got["scheduler"] == "sched.json"
    got.clear()
    assert main(["loop", str(path)]) == 0
    assert got["workers"] is None and got["scheduler"] is None
    monkeypatch.undo()
    monkeypatch.setattr(trace_module, "validate", lambda *a, **k: pytest.fail("a run started"))
    assert main(["loop", str(path), "--workers", "0", "--no-calibrate", "--out", str(tmp_path / "out")]) == 2
    assert "workers = 0" in capsys.readouterr().err


def test_skipped_candidates_give_the_reasons_of_one_after_another(tmp_path):
    """A candidate a scene cannot take and one it refuses (a key it does not know, a lambda of
    this module shipped to a worker): both found before any run, in a worker and tried again
    here, with the words of one after another."""
    pytest.importorskip("distributed")
    data = load_measured(_csv(tmp_path))
    refused = Candidate(name="no_such_key", represents="a key the scene does not know",
                        parameters={"x": Parameter(DIMENSIONLESS, low=0.0, high=1.0, default=0.0)},
                        overrides=lambda table, values: [f"interactions.0.no_such_key={values['x']!r}"])
    cands = ["subsoil_density", refused]  # the tiny bin has one layer: no subsoil
    nothing = ValidationResult(rows=[], runs=[], scene_set="paper", device="cpu", out_dir=tmp_path, seeds=[None, 1])
    common = dict(scene_set="paper", baseline=nothing, noise_seeds=(1,), signature_seeds=(), log=lambda m: None)
    par = trace_module.trace(data, cands, out_dir=tmp_path / "par", workers=2, **common)
    seq = trace_module.trace(data, cands, out_dir=tmp_path / "seq", **common)
    assert par.skipped == seq.skipped and not par.signatures and not (tmp_path / "par" / "runs").exists()
    assert par.skipped["subsoil_density"].startswith("not applicable: depth-dependent density")
    assert par.skipped["no_such_key"].startswith("the scene refuses it: ") and "no_such_key" in \
        par.skipped["no_such_key"]


def _same(a, b, out_a: Path, out_b: Path) -> None:
    assert list(a.signatures) == list(b.signatures) and a.skipped == b.skipped
    for name, sa in a.signatures.items():
        sb = b.signatures[name]
        assert np.array_equal(sa.slopes, sb.slopes, equal_nan=True), name
        assert sa.deltas == sb.deltas and sa.levels == sb.levels and sa.base == sb.base, name
        assert [Path(r).name for r in sa.runs] == [Path(r).name for r in sb.runs], name
    assert [f.describe() for f in a.ranking] == [f.describe() for f in b.ranking]
    text = [json.dumps(t.describe(), sort_keys=True).replace(str(o), "OUT") for t, o in ((a, out_a), (b, out_b))]
    assert text[0] == text[1]


@pytest.mark.slow
def test_two_workers_give_the_signatures_of_one_after_another(tmp_path):
    """Two conditions of the tiny bin, a hidden soil-tool friction, two candidates of one level
    each (objects made here, their overrides closures; rolling resistance settles a bed of its
    own in a worker, which the run one after another reads from the cache); the bed cache is
    shared, the run folders are not."""
    pytest.importorskip("distributed")
    opts = dict(cache_dir=tmp_path / "beds", frame_stride=100_000)
    data = load_measured(make_data(tmp_path / "data", ["interactions.2.static_friction=0.75"],
                                   conditions=CONDITIONS[:2], seeds=(7,), **opts))
    assert len(data.conditions()) == 2
    quiet = dict(scene_set="paper", device="cpu", log=lambda m: None, **opts)
    # seed 1 for the residual, the scene's for the signatures
    baseline = trace_module.baseline_with_seeds(data, (1,), out_dir=tmp_path / "base", **quiet)
    cands = [dataclasses.replace(CANDIDATES["soil_tool_friction"], levels={"static_friction": (0.9,)}),
             dataclasses.replace(CANDIDATES["rolling_resistance"], levels={"rolling_friction": (0.5,)})]
    common = dict(noise_seeds=(1,), signature_seeds=(), baseline=baseline, **quiet)
    t0 = time.perf_counter()
    par = trace_module.trace(data, cands, out_dir=tmp_path / "par", workers=2, **common)
    t1 = time.perf_counter()
    seq = trace_module.trace(data, cands, out_dir=tmp_path / "seq", workers=None, **common)
    t2 = time.perf_counter()
    print(f"signatures of {len(cands)} candidates: workers=2 {t1 - t0:.1f} s, one after another {t2 - t1:.1f} s")
    assert list(par.signatures) == ["soil_tool_friction", "rolling_resistance"] and not par.skipped
    assert all(np.isfinite(s.slopes).all() for s in par.signatures.values())
    assert all(len(s.runs) == 2 and all(Path(r).is_relative_to(tmp_path / "par") for r in s.runs)
               for s in par.signatures.values())
    assert [s.candidate for s in par.signatures.values()] == cands  # the caller's objects
    assert par.signatures["soil_tool_friction"].candidate is cands[0]
    _same(par, seq, tmp_path / "par", tmp_path / "seq")
    # the two run together at the corner of their levels: in a worker, as here
    names = ("soil_tool_friction", "rolling_resistance")
    (in_worker,) = map_pairs(data, [tuple(par.signatures[n] for n in names)], baseline, workers=2,
                             out_dir=tmp_path / "par", **quiet)
    here = trace_module.interacting_pair(data, *(seq.signatures[n] for n in names), baseline,
                                         out_dir=tmp_path / "seq", **quiet)
    assert in_worker.first is par.signatures[names[0]] and in_worker.second is par.signatures[names[1]]
    assert in_worker.corner == here.corner == {"soil_tool_friction.static_friction": 0.9,
                                               "rolling_resistance.rolling_friction": 0.5}
    assert np.isfinite(in_worker.corner_delta).all()
    assert np.array_equal(in_worker.corner_delta, here.corner_delta)
    assert np.array_equal(in_worker.interaction, here.interaction)
    assert np.array_equal(in_worker.spread, here.spread, equal_nan=True)  # one seed each: NaN rows
    assert [Path(r).name for r in in_worker.runs] == [Path(r).name for r in here.runs]
    assert all(Path(r).is_relative_to(tmp_path / "par") for r in in_worker.runs)
