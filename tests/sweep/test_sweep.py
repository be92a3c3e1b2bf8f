"""Running sweeps: the table, reuse, failures, a killed worker, a killed driver, the folder lock."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from warpdem.errors import ConfigError
from warpdem.io.run_folder import RunLock
from warpdem.sweep import POINT_FILE, folder_is_complete, read_table, run_sweep

pd = pytest.importorskip("pandas")
pytest.importorskip("pyarrow")

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
RAKES = '[grid]\n"opener.shape.rake_angle_deg" = [{}]\n'


def _rakes(*angles):
    return RAKES.format(", ".join(f"{a:.1f}" for a in angles))


def _quiet(_msg):
    pass


def _mtimes(out):
    return {p: p.stat().st_mtime_ns for p in sorted(Path(out, "points").glob("*/run.json"))}


def _check_table(result, out, n):
    """The table of the result and both files hold every point exactly once, complete, with its metrics."""
    df = result.frame()
    for table in (df, read_table(out), pd.read_csv(Path(out) / "results.csv")):
        assert len(table) == n and sorted(table["point"]) == list(range(n))
        assert (table["status"] == "complete").all(), table[["point", "status", "error"]]
        assert table["draught_mean_N"].notna().all() and table["vertical_force_mean_N"].notna().all()
    assert df["out_dir"].is_unique
    for folder, draught in zip(df["out_dir"], df["draught_mean_N"]):
        assert json.loads(Path(folder, "metrics.json").read_text())["draught_mean_N"] == draught
    return df


def test_sweep_in_this_process_and_a_second_run_runs_nothing(write_sweep, tmp_path):
    sweep = write_sweep(_rakes(45, 90))
    out = tmp_path / "out"
    first = run_sweep(sweep, out, workers=0, progress=False, log=_quiet)
    df = _check_table(first, out, 2)
    assert list(df["action"]) == ["ran", "ran"]
    assert list(df["opener.shape.rake_angle_deg"]) == [45.0, 90.0]
    assert set(first.files) == {"csv", "parquet"} and first.executor == "local"
    before = _mtimes(out)
    again = run_sweep(sweep, out, workers=0, progress=False, log=_quiet)
    assert list(again.frame()["action"]) == ["reused", "reused"]
    assert _mtimes(out) == before  # nothing ran again
    pd.testing.assert_series_equal(again.frame()["draught_mean_N"], df["draught_mean_N"])
    sw = json.loads((out / "sweep.json").read_text())
    assert [p["folder"] for p in sw["points"]] == [Path(f).name for f in df["out_dir"]]
    fresh = run_sweep(sweep, out, workers=0, progress=False, fresh=True, log=_quiet)
    assert list(fresh.frame()["action"]) == ["ran", "ran"]
    assert all(after > before[p] for p, after in _mtimes(out).items())
    pd.testing.assert_series_equal(fresh.frame()["draught_mean_N"], df["draught_mean_N"])  # the CPU repeats itself


def test_two_sweeps_in_one_folder_are_refused(write_sweep, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (out / ".lock").write_text(json.dumps({"pid": holder.pid, "host": os.uname().nodename, "since": "now"}))
        with pytest.raises(ConfigError, match="in use by a running warpdem"):
            run_sweep(write_sweep(_rakes(45)), out, workers=0, progress=False, log=_quiet)
    finally:
        holder.kill()
        holder.wait()
    with RunLock.acquire(out):  # held by this process, as a second sweep of ours would find it
        with pytest.raises(ConfigError, match="in use"):
            run_sweep(write_sweep(_rakes(45)), out, workers=0, progress=False, log=_quiet)


def test_sweep_on_a_dask_cluster_completes(cluster, write_sweep, tmp_path):
    out = tmp_path / "out"
    said = []
    # as `warpdem sweep --scheduler ADDRESS` does
    result = run_sweep(write_sweep(_rakes(35, 60, 90)), out, scheduler=cluster.scheduler_address, progress=False,
                       log=said.append)
    assert any(m.startswith("sweep: Dask dashboard ") for m in said)
    workers = {json.loads(Path(f, POINT_FILE).read_text())["worker"] for f in result.frame()["out_dir"]}
    df = _check_table(result, out, 3)
    assert result.executor == "dask" and list(df["action"]) == ["ran"] * 3
    assert all(w.split(":")[-1] != str(os.getpid()) for w in workers)  # run by the worker processes


def test_a_failing_point_is_reported_and_the_others_complete(cluster, write_sweep, tmp_path):
    import sweep_hooks
    from distributed import Client

    body = ('[[list]]\n"opener.shape.rake_angle_deg" = 45.0\n'
            f'[[list]]\n"opener.shape.rake_angle_deg" = 50.0\ndescription = "{sweep_hooks.FAIL}"\n'
            '[[list]]\n"opener.shape.rake_angle_deg" = 90.0\n')
    out = tmp_path / "out"
    scheduler_file = tmp_path / "scheduler.json"  # as `dask scheduler --scheduler-file` writes it
    scheduler_file.write_text(json.dumps({"address": cluster.scheduler_address}))
    with Client(cluster) as client:
        client.run(sweep_hooks.fail_marked_points)
    result = run_sweep(write_sweep(body), out, scheduler=str(scheduler_file), retries=1, progress=False, log=_quiet)
    df = result.frame()
    assert list(df["status"]) == ["complete", "failed", "complete"]
    bad = df.iloc[1]
    assert "SimulationError" in bad["error"] and "a failure the test asked for" in bad["error"]
    rec = json.loads(Path(bad["out_dir"], POINT_FILE).read_text())
    assert rec["status"] == "failed" and rec["attempts"] == 2  # the first try and one retry
    assert "failed" in result.summary()
    on_disk = read_table(out)
    assert list(on_disk["status"]) == ["complete", "failed", "complete"]
    assert on_disk["draught_mean_N"].notna().tolist() == [True, False, True]


def test_killing_a_worker_mid_sweep_still_completes_every_point_once(cluster, write_sweep, tmp_path):
    from distributed import Client

    out = tmp_path / "out"
    sweep = write_sweep(_rakes(35, 50, 65, 80))
    killed = []

    def kill_a_running_worker(_msg=None):
        if killed:
            return
        for rec_path in Path(out, "points").glob(f"*/{POINT_FILE}"):
            rec = json.loads(rec_path.read_text())
            if rec.get("status") == "running" and (rec_path.parent / "run.json").is_file():
                pid = int(rec["worker"].rsplit(":", 1)[1])
                os.kill(pid, signal.SIGKILL)
                killed.append((pid, rec_path.parent))
                return

    import threading

    stop = threading.Event()

    def watch():
        while not stop.is_set() and not killed:
            try:
                kill_a_running_worker()
            except (OSError, ValueError):  # a file being replaced this instant
                pass
            time.sleep(0.05)

    t = threading.Thread(target=watch, daemon=True)
    with Client(cluster) as client:
        t.start()
        try:
            result = run_sweep(sweep, out, client=client, retries=1, progress=False, log=_quiet)
        finally:
            stop.set()
            t.join()
        client.wait_for_workers(2, timeout=60)  # the nanny has started a new worker
    assert killed, "no worker was running a point to kill"
    df = _check_table(result, out, 4)
    victim = df[df["out_dir"] == str(killed[0][1])].iloc[0]
    # tried again elsewhere: run again, resumed, or (killed between its last file and its record) reused
    assert victim["attempts"] >= 2 and victim["action"] in ("ran", "resumed", "reused")


def test_a_sweep_resumed_after_killing_the_driver_runs_the_rest_only(write_sweep, tmp_path):
    pytest.importorskip("distributed")
    out = tmp_path / "out"
    sweep = write_sweep(_rakes(35, 50, 65, 80, 90))
    code = ("import warpdem.sweep as s; "
            f"s.run_sweep({str(sweep)!r}, {str(out)!r}, workers=1, progress=False)")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    driver = subprocess.Popen([sys.executable, "-c", code], env=env, start_new_session=True,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and driver.poll() is None:
            if any(folder_is_complete(f) for f in Path(out, "points").glob("*")):
                break
            time.sleep(0.05)
    finally:  # the driver, its scheduler and its worker processes (one process group) are killed at once
        os.killpg(driver.pid, signal.SIGKILL)
        driver.wait()
    done_before = {f.name: f.joinpath("run.json").stat().st_mtime_ns
                   for f in Path(out, "points").glob("*") if folder_is_complete(f)}
    assert 1 <= len(done_before) < 5
    result = run_sweep(sweep, out, workers=0, progress=False, log=_quiet)
    df = _check_table(result, out, 5)
    names = [Path(f).name for f in df["out_dir"]]
    for name, action in zip(names, df["action"]):
        assert (action == "reused") == (name in done_before)
    for name, mtime in done_before.items():
        assert Path(out, "points", name, "run.json").stat().st_mtime_ns == mtime  # not run again


def test_without_dask_the_points_run_here_and_the_result_says_so(write_sweep, tmp_path, monkeypatch):
    import warpdem.sweep.execute as execute

    monkeypatch.setattr(execute, "_has_dask", lambda: False)
    result = run_sweep(write_sweep(_rakes(45)), tmp_path / "out", progress=False, log=_quiet)
    assert result.executor == "local" and result.counts()["complete"] == 1
    assert any("dask.distributed is not installed" in n for n in result.notes)
    with pytest.raises(ConfigError, match="needs dask.distributed"):
        run_sweep(write_sweep(_rakes(45)), tmp_path / "out2", scheduler="tcp://127.0.0.1:1", progress=False,
                  log=_quiet)


def test_gpu_workers_are_pinned_one_per_gpu_and_declare_the_gpu_resource(monkeypatch):
    distributed = pytest.importorskip("distributed")
    import warpdem.sweep.execute as execute

    monkeypatch.setattr(execute, "sweep_devices", lambda device: ["cuda:0", "cuda:1"])  # as on a two-GPU machine
    with execute.local_cluster("cuda", workers=3) as cluster, \
            distributed.Client(cluster) as client:
        client.wait_for_workers(3, timeout=60)
        info = client.scheduler_info()["workers"]
        assert [w["resources"] for w in info.values()] == [{"GPU": 1}] * 3
        assert all(w["nthreads"] == 1 for w in info.values())
        pinned = client.run(lambda: os.environ.get("CUDA_VISIBLE_DEVICES"))
        assert sorted(pinned.values()) == ["0", "0", "1"]  # dealt round the GPUs


def test_points_packed_as_worlds_of_one_model_are_complete_points_and_reused(write_sweep, tmp_path):
    sweep = write_sweep(_rakes(45, 60, 90))
    out = tmp_path / "out"
    said = []
    first = run_sweep(sweep, out, workers=0, worlds=2, progress=False, log=said.append)
    df = _check_table(first, out, 3)
    assert list(df["action"]) == ["ran", "ran", "ran"]
    assert sum("as worlds of one model" in m for m in said) == 1  # two packed, the third alone
    worlds = [json.loads(Path(f, "run.json").read_text()).get("worlds", {}).get("count") for f in df["out_dir"]]
    assert worlds == [2, 2, None]
    points = [json.loads(Path(f, POINT_FILE).read_text()) for f in df["out_dir"]]
    assert [p["status"] for p in points] == ["complete"] * 3 and [p["action"] for p in points] == ["ran"] * 3
    before = _mtimes(out)
    again = run_sweep(sweep, out, workers=0, worlds=2, progress=False, log=_quiet)
    assert list(again.frame()["action"]) == ["reused"] * 3 and _mtimes(out) == before
    with pytest.raises(ConfigError, match="worlds = 0"):
        run_sweep(sweep, out, workers=0, worlds=0, progress=False, log=_quiet)


def test_a_pack_is_one_task_of_a_dask_cluster(cluster, write_sweep, tmp_path):
    out = tmp_path / "out"
    result = run_sweep(write_sweep(_rakes(45, 60, 90)), out, scheduler=cluster.scheduler_address, worlds=2,
                       progress=False, log=_quiet)
    df = _check_table(result, out, 3)
    assert result.executor == "dask" and list(df["action"]) == ["ran"] * 3
    records = [json.loads(Path(f, "run.json").read_text()) for f in df["out_dir"]]
    assert [r.get("worlds", {}).get("count") for r in records] == [2, 2, None]
    workers = [json.loads(Path(f, POINT_FILE).read_text())["worker"] for f in df["out_dir"]]
    assert workers[0] == workers[1]  # the pack's two worlds ran in one task
    assert all(w.split(":")[-1] != str(os.getpid()) for w in workers)


def test_the_points_of_a_pack_that_cannot_run_together_run_one_by_one(write_sweep, tmp_path, monkeypatch):
    import warpdem.run
    from warpdem.errors import SimulationError

    def fails(*_args, **_kwargs):
        raise SimulationError("a world went wrong")

    monkeypatch.setattr(warpdem.run, "run_worlds", fails)
    out = tmp_path / "out"
    said = []
    result = run_sweep(write_sweep(_rakes(45, 60)), out, workers=0, worlds=2, progress=False, log=said.append)
    df = _check_table(result, out, 2)
    assert any("did not run together as worlds (a world went wrong)" in m for m in said)
    assert all("worlds" not in json.loads(Path(f, "run.json").read_text()) for f in df["out_dir"])
