"""The run loop: resumed runs equal uninterrupted ones bit for bit (CPU), interrupted runs leave
files that open, and what cannot be resumed says so."""
import json
import signal

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from toy import ToyExperiment, quiet

from warpdem.errors import ConfigError
from warpdem.run import RunInterrupted, resume, run_experiment
from warpdem.runner import Observer

h5py = pytest.importorskip("h5py")
OPTS = dict(frame_stride=20, checkpoint_every=100, force_average=8, progress=False, log=quiet)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted run (with bonds: their State arrays must be checkpointed too)."""
    return run_experiment(ToyExperiment(bonds=True), tmp_path_factory.mktemp("ref") / "run", **OPTS)


def _datasets(path):
    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda name, obj: out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
        out["@metrics_json"] = f.attrs["metrics_json"]
        out["@status"] = f.attrs["status"]
    return out


def _usd_samples(path):
    from pxr import Usd

    stage = Usd.Stage.Open(str(path))
    out = {}
    for prim in stage.Traverse():
        for attr in prim.GetAttributes():
            for t in attr.GetTimeSamples():
                v = attr.Get(t)
                if hasattr(v, "GetReal"):  # Gf.Quatd
                    v = [v.GetReal(), *v.GetImaginary()]
                out[(str(attr.GetPath()), t)] = np.array(v, dtype=np.float64)
    return out, stage.GetEndTimeCode()


def assert_same_run(a, b):
    da, db = _datasets(a.files["hdf5"]), _datasets(b.files["hdf5"])
    assert sorted(da) == sorted(db)
    for k in da:
        if isinstance(da[k], np.ndarray):
            assert da[k].shape == db[k].shape and da[k].tobytes() == db[k].tobytes(), k
        else:
            assert da[k] == db[k], k
    assert a.files["forces_csv"].read_text() == b.files["forces_csv"].read_text()
    assert a.files["metrics_json"].read_text() == b.files["metrics_json"].read_text()
    pytest.importorskip("pxr")
    ua, ea = _usd_samples(a.files["usd"])
    ub, eb = _usd_samples(b.files["usd"])
    assert ea == eb and sorted(ua) == sorted(ub)
    for k in ua:
        assert ua[k].tobytes() == ub[k].tobytes(), k


@pytest.mark.parametrize("lose_last_checkpoint", [False, True], ids=["from-interrupt-checkpoint", "from-older"])
def test_resumed_run_equals_uninterrupted_run(tmp_path, reference, lose_last_checkpoint):
    out = tmp_path / "run"
    with pytest.raises(RunInterrupted) as info:
        run_experiment(ToyExperiment(bonds=True, interrupt_at=150), out, **OPTS)
    e = info.value
    assert e.exit_code == 130 and e.step == 150 and e.resumable
    assert f"warpdem resume {out}" in str(e)
    # the interrupted files open and hold what was done so far
    with h5py.File(out / "results.h5", "r") as f:
        assert f.attrs["status"] == "interrupted"
        assert f["tools/step_force"].shape[0] == 150 and f["frames/position"].shape[0] == 150 // 20 + 1
    samples, end = _usd_samples(out / "trajectory.usd")
    assert end == 150 // 20
    assert json.loads((out / "run.json").read_text())["status"] == "interrupted"
    ckpts = sorted(p.name for p in (out / "checkpoints").iterdir())
    assert ckpts == ["step_000000000100.npz", "step_000000000150.npz"]  # periodic + the one at the interrupt
    if lose_last_checkpoint:  # as if killed before the interrupt checkpoint: files hold 50 steps too many
        (out / "checkpoints" / ckpts[-1]).unlink()
    resumed = resume(out, experiment=ToyExperiment(bonds=True), progress=False, log=quiet)
    assert resumed.status == "complete" and resumed.resumed_from_step == (100 if lose_last_checkpoint else 150)
    assert resumed.steps == reference.steps
    assert_same_run(reference, resumed)
    rec = json.loads((out / "run.json").read_text())
    assert rec["status"] == "complete" and rec["resumes"][0]["from_step"] == resumed.resumed_from_step
    # how the solver stepped is on record (the pair scheme decides whether a GPU run repeats bit for bit)
    assert rec["solver"]["gather_pairs"] is False and rec["solver"]["skin_m"] > 0.0 and rec["solver"]["device"] == "cpu"


@settings(max_examples=6, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@example(step=50, signum=signal.SIGTERM, killed=True)  # before the first periodic checkpoint
@example(step=150, signum=signal.SIGINT, killed=True)
@given(step=st.integers(min_value=1, max_value=239), signum=st.sampled_from([signal.SIGINT, signal.SIGTERM]),
       killed=st.booleans())
def test_a_run_stopped_at_any_step_and_resumed_equals_the_uninterrupted_run(tmp_path_factory, reference, step, signum,
                                                                           killed):
    """Any step, either signal; ``killed``: the checkpoint the interrupt wrote is lost too, as
    with a kill -9 before it (resume then goes on from the newest periodic one, or from the
    start where none was written yet)."""
    assert reference.steps > 239
    out = tmp_path_factory.mktemp("stop") / "run"
    with pytest.raises(RunInterrupted) as info:
        run_experiment(ToyExperiment(bonds=True, interrupt_at=step, signum=signum), out, **OPTS)
    assert info.value.step == step and info.value.exit_code == 128 + int(signum)
    if killed:
        newest = sorted((out / "checkpoints").iterdir())[-1]
        assert newest.name == f"step_{step:012d}.npz"
        newest.unlink()
    periodic = [p for p in (out / "checkpoints").iterdir()] if (out / "checkpoints").is_dir() else []
    if not periodic:  # nothing to resume from: the run starts again, as the user is told
        with pytest.raises(ConfigError):
            resume(out, experiment=ToyExperiment(bonds=True), progress=False, log=quiet)
        return
    resumed = resume(out, experiment=ToyExperiment(bonds=True), progress=False, log=quiet)
    assert resumed.status == "complete" and resumed.steps == reference.steps
    assert_same_run(reference, resumed)


def test_resume_rebuilds_the_experiment_through_its_recorded_builder(tmp_path, reference):
    out = tmp_path / "run"
    with pytest.raises(RunInterrupted):
        run_experiment(ToyExperiment(bonds=True, interrupt_at=230), out, **OPTS)
    rec = json.loads((out / "run.json").read_text())
    assert rec["builder"] == "toy" and "factory" not in rec
    assert_same_run(reference, resume(out, progress=False, log=quiet))


def test_what_cannot_be_resumed_says_why(tmp_path, reference):
    with pytest.raises(ConfigError, match="already complete"):
        resume(reference.out_dir, progress=False, log=quiet)
    with pytest.raises(ConfigError, match="holds no warpdem run"):
        resume(tmp_path, progress=False, log=quiet)
    with pytest.raises(ConfigError, match="no such directory"):
        resume(tmp_path / "nowhere", progress=False, log=quiet)
    out = tmp_path / "run"
    with pytest.raises(RunInterrupted):
        run_experiment(ToyExperiment(interrupt_at=50), out, **OPTS)
    with pytest.raises(ConfigError, match="builds a different model from the one this run used"):
        resume(out, experiment=ToyExperiment(nx=15), progress=False, log=quiet)
    with pytest.raises(ConfigError, match="already holds a run"):
        run_experiment(ToyExperiment(), out, **OPTS)
    for p in (out / "checkpoints").iterdir():
        p.unlink()
    with pytest.raises(ConfigError, match="before its first checkpoint"):
        resume(out, progress=False, log=quiet)


def test_sigterm_sets_exit_code_143_and_checkpoints_without_periodic_checkpoints(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(RunInterrupted) as info:
        run_experiment(ToyExperiment(duration=0.01, interrupt_at=33, signum=signal.SIGTERM), out,
                       **{**OPTS, "checkpoint_every": 0})
    assert info.value.exit_code == 143 and "SIGTERM" in str(info.value)
    assert [p.name for p in (out / "checkpoints").iterdir()] == ["step_000000000033.npz"]
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # handlers are put back


def test_bad_options_are_config_errors(tmp_path):
    for kw, match in ((dict(frame_stride=0), "frame_stride"), (dict(checkpoint_every=-1), "checkpoint_every"),
                      (dict(usd_color="rainbow"), "usd_color"), (dict(device="cuda:9"), "cuda:9")):
        with pytest.raises(ConfigError, match=match):
            run_experiment(ToyExperiment(), tmp_path / "x", **{**OPTS, **kw})
    (tmp_path / "file").write_text("")
    with pytest.raises(ConfigError, match="not writable|not a directory"):
        run_experiment(ToyExperiment(), tmp_path / "file" / "out", **OPTS)


def test_progress_bar_shows_simulated_time_and_steps_per_second(tmp_path, capsys):
    run_experiment(ToyExperiment(duration=0.01), tmp_path / "run", **{**OPTS, "progress": True})
    err = capsys.readouterr().err
    assert "simulated" in err and "0.0100/0.0100 s" in err and "100%" in err
    rate = float(err.rsplit(", ", 1)[1].split(" steps/s")[0])
    assert rate > 0


def test_metrics_can_be_recomputed_from_the_saved_results(reference):
    """What a notebook does: the same analysis functions on a saved run folder give back
    metrics.json (first and last frame), and other frames give the metrics part-way."""
    from warpdem.run import metrics_from_results

    saved = json.loads((reference.out_dir / "metrics.json").read_text())
    again = metrics_from_results(reference.out_dir)
    assert saved and again.keys() == saved.keys()
    for key, value in saved.items():
        assert again[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
    assert "broken_bond_fraction" in again
    midway = metrics_from_results(reference.out_dir, after_frame=1)
    assert midway.keys() == saved.keys()


def test_a_folder_made_by_other_source_is_measured_again_or_run_again(tmp_path):
    """A complete run folder records the source that made it (run.json ``sources``). Reused as it
    is under the same source; its metrics measured again from its results, without simulating,
    where only the analysis source differs; run again where the engine source differs."""
    from warpdem.provenance import run_sources
    from warpdem.sweep import run_in_folder

    folder = tmp_path / "run"
    opts = {k: v for k, v in OPTS.items() if k not in ("progress", "log")}
    said = []

    def again():
        return run_in_folder(lambda: ToyExperiment(bonds=True), folder, "cpu", opts, log=said.append)

    first = again()
    rec = json.loads((folder / "run.json").read_text())
    assert first.action == "ran" and rec["sources"] == run_sources()
    assert again().action == "reused"
    # metrics of another analysis: measured again from the results, the simulation untouched
    saved = json.loads((folder / "metrics.json").read_text())
    (folder / "metrics.json").write_text(json.dumps({**saved, "draught_mean_N": -1.0}))
    rec["sources"] = {**rec["sources"], "analysis": "other"}
    (folder / "run.json").write_text(json.dumps(rec))
    h5 = (folder / "results.h5").stat().st_mtime_ns
    got = again()
    assert got.action == "reused" and got.metrics["draught_mean_N"] == pytest.approx(saved["draught_mean_N"])
    assert (folder / "results.h5").stat().st_mtime_ns == h5
    assert json.loads((folder / "run.json").read_text())["sources"] == run_sources()
    assert any("measured again" in m for m in said)
    # made by another engine: run again
    rec = json.loads((folder / "run.json").read_text())
    rec["sources"] = {**rec["sources"], "engine": "other"}
    (folder / "run.json").write_text(json.dumps(rec))
    assert again().action == "ran" and (folder / "results.h5").stat().st_mtime_ns != h5


class _FailsAt(Observer):
    """An observer that breaks once the run reaches ``at`` steps."""

    def __init__(self, at):
        self.at = at

    def observe(self, run):
        if run.step >= self.at:
            raise RuntimeError(f"observer broke at step {run.step}")


def test_a_failing_observer_leaves_a_resumable_checkpoint(tmp_path, reference):
    out = tmp_path / "run"
    with pytest.raises(RuntimeError, match="observer broke at step 140"):
        run_experiment(ToyExperiment(bonds=True), out, observers=[_FailsAt(130)], **OPTS)
    assert json.loads((out / "run.json").read_text())["status"] == "failed"
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["step_000000000100.npz",
                                                                       "step_000000000140.npz"]
    resumed = resume(out, experiment=ToyExperiment(bonds=True), progress=False, log=quiet)
    assert resumed.resumed_from_step == 140
    assert_same_run(reference, resumed)


def test_resume_imports_no_name_read_from_the_run_record(tmp_path, monkeypatch):
    """A run folder is data: a ``factory`` in run.json (as records of an older warpdem have) is
    never imported, and a record naming one and no builder is refused, saying so."""
    import importlib

    out = tmp_path / "run"
    with pytest.raises(RunInterrupted):
        run_experiment(ToyExperiment(interrupt_at=50), out, **OPTS)
    rec = json.loads((out / "run.json").read_text())
    del rec["builder"]

    def no_import(name, *a, **kw):
        raise AssertionError(f"imported {name}")

    monkeypatch.setattr(importlib, "import_module", no_import)
    for factory in ("subprocess:run", "warpdem.scenes:load_scene_dict"):
        rec["factory"] = factory
        (out / "run.json").write_text(json.dumps(rec))
        with pytest.raises(ConfigError, match=f"factory = '{factory}', not by a builder: a record of an older"):
            resume(out, progress=False, log=quiet)
    rec["builder"] = "subprocess:run"
    (out / "run.json").write_text(json.dumps(rec))
    with pytest.raises(ConfigError, match="builder = 'subprocess:run': not a known experiment builder"):
        resume(out, progress=False, log=quiet)


def test_an_analysis_parameter_compute_all_does_not_take_is_an_error_naming_it(tmp_path):
    class Misspelt(ToyExperiment):
        def analysis_parameters(self):
            return {**super().analysis_parameters(), "opener_widht": 0.012}

    with pytest.raises(ConfigError, match="analysis parameter 'opener_widht': not a keyword of compute_all"):
        run_experiment(Misspelt(), tmp_path / "run", **OPTS)
    assert not (tmp_path / "run" / "run.json").exists()  # refused before anything ran


def test_the_record_and_the_result_give_the_seconds_of_each_phase(reference):
    """run.json's timings_s holds every phase of TIMINGS: measured phases as seconds >= 0 (the
    toy says nothing of insertion and settling: null), the same table as RunResult.timings_s;
    the solver's time and the outputs' together are no more than the run's wall time."""
    from warpdem.io.run_folder import TIMINGS

    t = json.loads((reference.out_dir / "run.json").read_text())["timings_s"]
    assert list(t) == list(TIMINGS) and t == reference.timings_s
    assert t["insertion"] is None and t["settling"] is None
    for k in ("prepare", "pass", "frames", "checkpoints", "writer_drain", "analysis", "plots"):
        assert isinstance(t[k], float) and t[k] >= 0.0, k
    assert t["pass"] > 0.0 and t["frames"] > 0.0 and t["checkpoints"] > 0.0
    assert t["pass"] + t["frames"] + t["checkpoints"] + t["writer_drain"] <= 1.05 * reference.wall_time


def test_a_resumed_run_adds_its_timings_to_the_record(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(RunInterrupted):
        run_experiment(ToyExperiment(interrupt_at=150), out, **OPTS)
    before = json.loads((out / "run.json").read_text())["timings_s"]
    assert before["pass"] > 0.0 and before["analysis"] is None  # interrupted before the last files
    resumed = resume(out, experiment=ToyExperiment(), progress=False, log=quiet)
    after = resumed.timings_s
    for k in ("prepare", "pass", "frames", "checkpoints"):
        assert after[k] > before[k], k
    assert after["analysis"] > 0.0


@pytest.mark.parametrize("bad, match", [
    (None, r"no timings_s \(a table of prepare, insertion"),
    ("drop-pass", r"no timings_s\.pass"),
    ({"lunch": 1.0}, r"timings_s\.lunch \(not a phase\)"),
    ({"pass": -1.0}, r"timings_s\.pass \(seconds >= 0 or null, not -1\.0\)"),
    ({"pass": "fast"}, r"timings_s\.pass \(seconds >= 0 or null, not 'fast'\)"),
    ({"pass": True}, r"timings_s\.pass \(seconds >= 0 or null, not True\)"),
])
def test_a_record_with_bad_timings_is_refused(tmp_path, bad, match):
    out = tmp_path / "run"
    with pytest.raises(RunInterrupted):
        run_experiment(ToyExperiment(interrupt_at=50), out, **OPTS)
    rec = json.loads((out / "run.json").read_text())
    if bad is None:
        del rec["timings_s"]
    elif bad == "drop-pass":
        del rec["timings_s"]["pass"]
    else:
        rec["timings_s"].update(bad)
    (out / "run.json").write_text(json.dumps(rec))
    with pytest.raises(ConfigError, match=match):
        resume(out, experiment=ToyExperiment(), progress=False, log=quiet)
