"""Running a sweep's points on Dask (or one by one here) and gathering the table.

:func:`run_sweep` locks the sweep's folder (``.lock``, :class:`warpdem.io.run_folder.RunLock`:
two sweeps writing one folder are refused), writes ``sweep.json``, finds every point whose
folder (``points/<scene>-<hash>``) already holds a complete run, and runs the rest:

* by default on a Dask cluster of this machine, one worker process per device: the CPU
  (``workers`` processes of one thread; default one), or each CUDA GPU, pinned by
  ``CUDA_VISIBLE_DEVICES`` and declaring the worker resource ``GPU = 1``;
* with ``scheduler``, on an existing Dask cluster (a scheduler address, or the path of a
  scheduler file); GPU points ask for the resource ``GPU = 1`` where the workers declare it;
* with ``workers = 0`` (or without dask.distributed installed), one by one in this process.

A point whose run raises is recorded with its error and tried again ``retries`` times (Dask's
task retries) while the others go on; a worker that dies has its points run again elsewhere
(the run folder's lock of a dead process is taken over, and the run resumed from its newest
checkpoint). The table ``results.csv`` and ``results.parquet`` (one row per point: the varied
keys, every metric of ``metrics.json``, status, action, error, tries, device, particles, wall
time, folder) is written as points finish and rebuilt from the point folders at every start:
a killed sweep loses nothing finished, and runs the rest when started again.
"""
from __future__ import annotations

import csv
import math
import os
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from .folder import folder_is_complete, read_metrics
from .point import (
    PointFailed,
    read_point_file,
    run_alone,
    run_pack,
    run_pack_in_worker,
    run_point_in_worker,
    task_device,
)
from .spec import Point, Sweep, load_sweep

__all__ = ["SWEEP_FILES", "TABLE_COLUMNS", "SweepResult", "local_cluster", "run_sweep", "sweep_devices"]

SWEEP_FILES = {"sweep_json": "sweep.json", "csv": "results.csv", "parquet": "results.parquet", "points": "points"}
"""The files of a sweep's folder by key."""

TABLE_COLUMNS = ("status", "action", "error", "attempts", "device", "particle_count", "wall_time_s", "out_dir",
                 "key")
"""The columns of the table after the varied keys and the metrics: status (``complete``,
``failed``, ``pending``), action (``ran``, ``resumed``, ``reused``), the last error, the tries,
the run's device, particles, wall time (s), the point's folder and hash."""


@dataclass
class SweepResult:
    """A finished (or stopped) sweep: its rows (one dict per point, :meth:`columns` in order),
    folder, files, the Dask dashboard's link where a cluster was used, and notes."""

    sweep: Sweep
    out_dir: Path
    rows: list[dict[str, Any]]
    files: dict[str, Path] = field(default_factory=dict)
    dashboard_link: str | None = None
    executor: str = "dask"
    notes: list[str] = field(default_factory=list)

    def columns(self) -> list[str]:
        """The table's columns: point, label, the varied keys, the metrics, :data:`TABLE_COLUMNS`."""
        return table_columns(self.sweep, self.rows)

    def counts(self) -> dict[str, int]:
        """Points by status."""
        out = {"complete": 0, "failed": 0, "pending": 0}
        for r in self.rows:
            out[r["status"]] = out.get(r["status"], 0) + 1
        return out

    def frame(self) -> Any:
        """The table as a pandas DataFrame (needs pandas)."""
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("the sweep's table as a DataFrame needs pandas (pip install warpdem[sweep])") from None
        cols = self.columns()
        return pd.DataFrame([_normal_row(r, cols) for r in _typed(self.rows, cols)], columns=cols)

    def summary(self) -> str:
        """A few lines for the terminal."""
        c = self.counts()
        lines = [f"sweep {self.sweep.name}: {len(self.rows)} points, {c['complete']} complete, {c['failed']} failed"
                 + (f", {c['pending']} not run" if c["pending"] else "")]
        for r in self.rows:
            if r["status"] == "failed":
                lines.append(f"  point {r['point']} ({r['label']}): {r['error']}")
        for key, p in self.files.items():
            lines.append(f"  {key:8s} {p}")
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# the table
# --------------------------------------------------------------------------------------------


def _metric_keys(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    keys: dict[str, None] = {}
    for r in rows:
        for k in r.get("_metrics", ()):
            keys.setdefault(k, None)
    return list(keys)


def table_columns(sweep: Sweep, rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The columns of the table of ``sweep`` with ``rows``."""
    fixed = {"point", "label", *sweep.keys, *TABLE_COLUMNS}
    return ["point", "label", *sweep.keys, *[k for k in _metric_keys(rows) if k not in fixed], *TABLE_COLUMNS]


def _normal_row(row: Mapping[str, Any], cols: Sequence[str]) -> dict[str, Any]:
    metrics = row.get("_metrics", {})
    return {c: row.get(c, metrics.get(c)) for c in cols}


def _typed(rows: Sequence[Mapping[str, Any]], cols: Sequence[str]) -> list[dict[str, Any]]:
    """Rows whose numeric columns hold one type: a column of ints and floats becomes floats;
    NaN and infinities become None (missing)."""
    flat = [_normal_row(r, cols) for r in rows]
    for c in cols:
        kinds = {type(r[c]) for r in flat if r[c] is not None}
        if kinds and kinds <= {int, float} and float in kinds:
            for r in flat:
                if r[c] is not None:
                    r[c] = float(r[c])
        if kinds and not kinds <= {int, float, bool, str}:
            for r in flat:
                if r[c] is not None and not isinstance(r[c], (int, float, bool, str)):
                    r[c] = str(r[c])
        elif len(kinds) > 1 and str in kinds:
            for r in flat:
                if r[c] is not None:
                    r[c] = str(r[c])
    for r in flat:
        for c, v in r.items():
            if isinstance(v, float) and not math.isfinite(v):
                r[c] = None
    return flat


def write_table(result: SweepResult) -> dict[str, Path]:
    """Write ``results.csv`` (and ``results.parquet`` where pyarrow is installed) atomically."""
    cols = result.columns()
    rows = _typed(result.rows, cols)
    out = result.out_dir
    files: dict[str, Path] = {}
    path = out / SWEEP_FILES["csv"]
    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({c: "" if r[c] is None else r[c] for c in cols})
    os.replace(tmp, path)
    files["csv"] = path
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        note = "no results.parquet: pyarrow is not installed (pip install warpdem[sweep])"
        if note not in result.notes:
            result.notes.append(note)
    else:
        path = out / SWEEP_FILES["parquet"]
        tmp = path.with_name(f".{path.name}.tmp")
        pq.write_table(pa.Table.from_pylist(rows, schema=_schema(pa, rows, cols)), tmp)
        os.replace(tmp, path)
        files["parquet"] = path
    result.files = files
    return files


def _schema(pa: Any, rows: Sequence[Mapping[str, Any]], cols: Sequence[str]) -> Any:
    types = {bool: pa.bool_(), int: pa.int64(), float: pa.float64(), str: pa.string()}
    fields = []
    for c in cols:
        kinds = {type(r[c]) for r in rows if r[c] is not None}
        fields.append(pa.field(c, types[kinds.pop()] if len(kinds) == 1 else pa.float64() if kinds else pa.null()))
    return pa.schema(fields)


def _row(point: Point, folder: Path, status: str, **more: Any) -> dict[str, Any]:
    row = {"point": point.index, "label": point.label, **point.values, "status": status, "action": None,
           "error": None, "attempts": None, "device": None, "particle_count": None, "wall_time_s": None,
           "out_dir": str(folder), "key": point.key, "_metrics": {}}
    row.update(more)
    return row


def _row_from_folder(point: Point, folder: Path) -> dict[str, Any]:
    """The row of ``point`` as its folder has it: complete (reused), failed before, or pending."""
    rec = folder_is_complete(folder)
    prev = read_point_file(folder)
    if rec is not None:
        return _row(point, folder, "complete", action="reused", _metrics=read_metrics(folder),
                    device=rec.get("device"), particle_count=rec.get("particle_count"),
                    wall_time_s=rec.get("wall_time_s"), attempts=prev.get("attempts"),
                    error=(rec.get("summary") or {}).get("metrics_error"))
    if prev.get("key") == point.key and prev.get("status") == "failed":
        return _row(point, folder, "failed", error=prev.get("error"), attempts=prev.get("attempts"))
    return _row(point, folder, "pending")


# --------------------------------------------------------------------------------------------
# devices and clusters
# --------------------------------------------------------------------------------------------


def sweep_devices(device: str) -> list[str]:
    """The devices of ``device``: ``cpu``; ``cuda`` (every CUDA GPU here); ``cuda:N``; or a
    comma-separated list of ``cuda:N``. Raises :class:`ConfigError` for a device not here."""
    from ..run import check_device

    text = str(device).strip()
    if text == "cpu":
        return ["cpu"]
    if text == "cuda":
        import warp as wp

        wp.init()
        n = wp.get_cuda_device_count()
        if n == 0:
            raise ConfigError("device = 'cuda': no CUDA device here")
        return [f"cuda:{i}" for i in range(n)]
    devices = [d.strip() for d in text.split(",") if d.strip()]
    if not devices or any(not d.startswith("cuda:") for d in devices) and devices != ["cpu"]:
        raise ConfigError(f"device = {device!r}: must be cpu, cuda, cuda:N or cuda:N,cuda:M,...")
    for d in devices:
        check_device(d)
    return devices


def local_cluster(device: str = "cpu", workers: int | None = None, *, dashboard_address: str | None = ":0") -> Any:
    """A Dask cluster of worker processes on this machine (loopback), one thread each: for
    ``cpu``, ``workers`` workers (default one); for CUDA devices, one worker per GPU (or
    ``workers`` of them, dealt round the GPUs), each pinned to its GPU by
    ``CUDA_VISIBLE_DEVICES`` and declaring the worker resource ``GPU = 1``. Needs
    dask.distributed."""
    import logging

    from distributed import LocalCluster, Nanny, Scheduler, SpecCluster

    devices = sweep_devices(device)
    if devices == ["cpu"]:
        return LocalCluster(n_workers=workers or 1, threads_per_worker=1, processes=True, host="127.0.0.1",
                            dashboard_address=dashboard_address, silence_logs=logging.ERROR)
    n = workers or len(devices)
    specs = {}
    for i in range(n):
        ordinal = devices[i % len(devices)].split(":", 1)[1]
        specs[f"gpu{ordinal}-{i}"] = {"cls": Nanny, "options": {
            "nthreads": 1, "host": "127.0.0.1", "env": {"CUDA_VISIBLE_DEVICES": ordinal}, "resources": {"GPU": 1}}}
    return SpecCluster(workers=specs, scheduler={"cls": Scheduler, "options": {
        "host": "127.0.0.1", "dashboard_address": dashboard_address}}, silence_logs=logging.ERROR)


def _connect(scheduler: str) -> Any:
    from distributed import Client

    if os.path.isfile(scheduler):
        return Client(scheduler_file=scheduler)
    return Client(scheduler)


def _has_dask() -> bool:
    try:
        import distributed  # noqa: F401
    except ImportError:
        return False
    return True


# --------------------------------------------------------------------------------------------
# progress
# --------------------------------------------------------------------------------------------


class _Progress:
    """Points done, failed and running, and the time left (tqdm; plain lines without it)."""

    def __init__(self, total: int, done: int, show: bool, say: Callable[[str], None]) -> None:
        self.bar = None
        self.say = say
        self.show = show
        self.total = total
        if show:
            try:
                from tqdm.auto import tqdm

                self.bar = tqdm(total=total, initial=done, unit="point", desc="sweep", dynamic_ncols=True)
            except ImportError:
                self.bar = None

    def update(self, done: int, failed: int, running: int, finished: int = 0) -> None:
        if self.bar is not None:
            if finished:
                self.bar.update(finished)
            self.bar.set_postfix_str(f"done {done}, failed {failed}, running {running}", refresh=True)
        elif self.show and finished:
            self.say(f"sweep: {done + failed}/{self.total} points ({done} done, {failed} failed, {running} running)")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


# --------------------------------------------------------------------------------------------
# running
# --------------------------------------------------------------------------------------------


def run_sweep(
    sweep: Sweep | str | os.PathLike,
    out_dir: str | os.PathLike | None = None,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    device: str = "cpu",
    retries: int | None = None,
    progress: bool = True,
    fresh: bool = False,
    client: Any = None,
    worlds: int = 1,
    log: Callable[[str], None] | None = None,
) -> SweepResult:
    """Run every point of ``sweep`` not yet complete in ``out_dir`` and gather the table.

    Args:
        sweep: a :class:`Sweep`, or the path of a sweep file or of a scene file with a
            ``[sweep]`` table (:func:`~warpdem.sweep.load_sweep`).
        out_dir: the sweep's folder (default ``out/sweep-<name>``).
        scheduler: the address (``tcp://host:8786``) or scheduler file of a running Dask
            cluster to run on (default: a cluster of this machine, :func:`local_cluster`).
        workers: worker processes of the cluster of this machine (default one per device); 0:
            run the points one by one in this process.
        device: ``cpu``, ``cuda`` (every GPU here), ``cuda:N`` or ``cuda:N,cuda:M``.
        retries: tries of a failed point after its first (default the sweep's ``retries``).
        progress: show the points done, failed and running and the time left.
        fresh: run every point again (a complete point's folder is run from the start).
        client: a ``distributed.Client`` to run on (instead of ``scheduler``).
        worlds: run the points up to this many at a time as worlds of one model
            (:func:`warpdem.run.run_worlds`: tool passes that share materials, time step and
            pass, as the points of a sweep over rake angle or depth do; each keeps its folder,
            none keeps checkpoints), each pack one task of the executor, on one device; the
            points of a pack that cannot run together run one by one in its task
            (:func:`~warpdem.sweep.point.run_pack`). 1: every point its own task.
        log: takes each message; default print.

    Raises:
        ConfigError: a bad sweep, device or folder, a folder another sweep is writing,
            ``worlds`` (a whole number >= 1) beside run options worlds do not write (a USD
            trajectory, checkpoints).
    """
    from ..io.run_folder import RunLock, write_json

    say = log if log is not None else (lambda msg: print(msg, flush=True))
    if not isinstance(sweep, Sweep):
        sweep = load_sweep(sweep)
    if workers is not None and (not isinstance(workers, int) or isinstance(workers, bool) or workers < 0):
        raise ConfigError(f"workers = {workers!r}: must be a whole number >= 0")
    from ..run import check_worlds

    check_worlds(worlds)
    unpackable = (["usd"] if sweep.run_options.get("usd") else []) + sorted(
        k for k in ("checkpoint_every", "checkpoint_interval_s", "keep_checkpoints") if k in sweep.run_options)
    if worlds > 1 and unpackable:
        raise ConfigError(f"worlds = {worlds}: the sweep's run options ask for {', '.join(unpackable)}, which worlds "
                          f"of one model do not write; set them off or run with worlds = 1")
    tries_after = sweep.retries if retries is None else retries
    if not isinstance(tries_after, int) or isinstance(tries_after, bool) or tries_after < 0:
        raise ConfigError(f"retries = {tries_after!r}: must be a whole number >= 0")
    devices = sweep_devices(device) if scheduler is None and client is None else None
    out = Path(out_dir) if out_dir is not None else Path("out") / f"sweep-{sweep.name}"
    if out.exists() and not out.is_dir():
        raise ConfigError(f"sweep folder {str(out)!r}: exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    lock = RunLock.acquire(out, say)
    try:
        write_json(out / SWEEP_FILES["sweep_json"], {**sweep.describe(), "device": device})
        points_dir = out / SWEEP_FILES["points"]
        folders = {p.index: points_dir / p.folder_name for p in sweep.points}
        rows = {p.index: (_row(p, folders[p.index], "pending") if fresh else _row_from_folder(p, folders[p.index]))
                for p in sweep.points}
        result = SweepResult(sweep, out, [rows[p.index] for p in sweep.points])
        write_table(result)
        todo = [p for p in sweep.points if rows[p.index]["status"] != "complete"]
        reused = len(sweep.points) - len(todo)
        say(f"sweep {sweep.name}: {len(sweep.points)} points, {reused} complete already, {len(todo)} to run "
            f"-> {out}")
        if todo:
            options = dict(sweep.run_options)
            if fresh:
                for p in todo:
                    _clear(folders[p.index])
            use_dask = client is not None or scheduler is not None or workers != 0
            if use_dask and not _has_dask():
                if scheduler is not None or client is not None:
                    raise ConfigError("--scheduler needs dask.distributed (pip install warpdem[sweep])")
                use_dask = False
                result.notes.append("dask.distributed is not installed: the points ran one by one in this process")
                say(f"sweep: {result.notes[-1]}")
            runner = _run_dask if use_dask else _run_here
            result.executor = "dask" if use_dask else "local"
            try:
                runner(result, rows, _tasks(todo, worlds), folders, devices, device, options, tries_after, progress,
                       scheduler, client, workers, say)
            finally:  # interrupted too: the table holds every point finished so far
                result.rows = [rows[p.index] for p in sweep.points]
                write_table(result)
        return result
    finally:
        lock.release()


def _clear(folder: Path) -> None:
    """Make ``folder`` run from the start: the files of its run (and its checkpoints) go."""
    import shutil

    from ..io.run_folder import FILES

    for name in FILES.values():
        p = folder / name
        if p.is_dir():
            shutil.rmtree(p)
        else:
            p.unlink(missing_ok=True)


def _done(rows: dict[int, dict], point: Point, folder: Path, got: Mapping[str, Any]) -> None:
    rows[point.index] = _row(point, folder, "complete", action=got["action"], _metrics=dict(got["metrics"]),
                             device=got.get("device"), particle_count=got.get("particle_count"),
                             wall_time_s=got.get("wall_time_s"), attempts=got.get("attempts"),
                             error=got.get("metrics_error"))


def _failed(rows: dict[int, dict], point: Point, folder: Path, error: str) -> None:
    prev = read_point_file(folder)
    attempts = prev.get("attempts") if prev.get("key") == point.key else None
    rows[point.index] = _row(point, folder, "failed", error=error, attempts=attempts)


def _counts(rows: Mapping[int, Mapping[str, Any]]) -> tuple[int, int]:
    done = sum(r["status"] == "complete" for r in rows.values())
    failed = sum(r["status"] == "failed" for r in rows.values())
    return done, failed


class _Table:
    """Writes the table as points finish, at most every ``interval_s`` seconds (and at the end)."""

    def __init__(self, result: SweepResult, rows: dict[int, dict], interval_s: float = 2.0) -> None:
        self.result, self.rows, self.interval_s = result, rows, interval_s
        self.last = 0.0

    def write(self, force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self.last >= self.interval_s:
            self.result.rows = [self.rows[p.index] for p in self.result.sweep.points]
            write_table(self.result)
            self.last = now


def _tasks(todo: Sequence[Point], worlds: int) -> list[list[Point]]:
    """The points of ``todo`` as the executor's tasks: packs of at most ``worlds`` points that
    run as worlds of one model (:func:`warpdem.run.world_batches`: tool passes of one pack
    key), then every other point alone."""
    if worlds <= 1:
        return [[p] for p in todo]
    from ..run import EXPERIMENT_BUILDERS, world_batches

    packs = world_batches([EXPERIMENT_BUILDERS[p.builder](p.config) for p in todo], worlds)
    packed = {k for indices in packs for k in indices}
    return [[todo[k] for k in indices] for indices in packs] + [[p] for k, p in enumerate(todo) if k not in packed]


def _outcome(rows: dict[int, dict], point: Point, folder: Path, got: Mapping[str, Any],
             say: Callable[[str], None] | None) -> None:
    """A point's outcome (what :func:`~warpdem.sweep.point.run_alone` or
    :func:`~warpdem.sweep.point.run_pack` returns) into the table; a failure said to ``say``
    (None: said where it ran)."""
    if "error" in got:
        _failed(rows, point, folder, got["error"])
        if say is not None:
            say(f"sweep: point {point.index} ({point.label}) failed: {got['error']}")
    else:
        _done(rows, point, folder, got)


def _pack_said(task: Sequence[Point]) -> str:
    return f"sweep: points {', '.join(str(p.index) for p in task)} as worlds of one model"


def _run_here(result: SweepResult, rows: dict[int, dict], tasks: Sequence[Sequence[Point]],
              folders: Mapping[int, Path], devices: Sequence[str] | None, device: str, options: dict, tries_after: int,
              progress: bool, _scheduler: Any, _client: Any, _workers: Any, say: Callable[[str], None]) -> None:
    """Every task (a point, or a pack of points as worlds of one model) in this process, one
    after another, on the first device."""
    here = (devices or [task_device(device)])[0]
    table = _Table(result, rows, 0.0)
    done, failed = _counts(rows)
    todo = [p for task in tasks for p in task]
    bar = _Progress(len(rows), done + failed - sum(rows[p.index]["status"] == "failed" for p in todo), progress, say)
    try:
        for task in tasks:
            for p in task:
                if rows[p.index]["status"] == "failed":  # tried again now: no longer counted as failed
                    rows[p.index]["status"] = "pending"
            done, failed = _counts(rows)
            bar.update(done, failed, len(task))
            if len(task) > 1:
                say(_pack_said(task))
                outcomes = run_pack(list(task), [folders[p.index] for p in task], here, options, tries_after,
                                    log=say)
            else:
                outcomes = [run_alone(task[0], folders[task[0].index], here, options, tries_after, say)]
            for p, got in zip(task, outcomes):  # each failed try was said as it ran
                _outcome(rows, p, folders[p.index], got, None)
            done, failed = _counts(rows)
            bar.update(done, failed, 0, finished=len(task))
            table.write()
    finally:
        bar.close()


def _run_dask(result: SweepResult, rows: dict[int, dict], tasks: Sequence[Sequence[Point]],
              folders: Mapping[int, Path], devices: Sequence[str] | None, device: str, options: dict, tries_after: int,
              progress: bool, scheduler: str | None, client: Any, workers: int | None,
              say: Callable[[str], None]) -> None:
    """Every task (a point, or a pack of points as worlds of one model) as a Dask task (with
    ``retries``), on ``client``, the cluster at ``scheduler`` or a cluster of this machine."""
    from distributed import Client, wait
    from distributed.client import FutureCancelledError

    cluster = own_client = None
    try:
        if client is None:
            if scheduler is not None:
                client = own_client = _connect(scheduler)
            else:
                cluster = local_cluster(device, workers)
                client = own_client = Client(cluster)
        result.dashboard_link = client.dashboard_link
        say(f"sweep: Dask dashboard {client.dashboard_link}")
        gpu = device.startswith("cuda")
        resources = None
        if gpu and any("GPU" in (w.get("resources") or {}) for w in _workers_info(client).values()):
            resources = {"GPU": 1}
        where = "cuda:0" if gpu and cluster is not None else device  # a worker of ours sees its own GPU only
        tag = uuid.uuid4().hex[:8]
        futures = {}
        for task in tasks:
            for p in task:
                if rows[p.index]["status"] == "failed":
                    rows[p.index]["status"] = "pending"
            if len(task) > 1:
                say(_pack_said(task))
                fut = client.submit(run_pack_in_worker, list(task), [str(folders[p.index]) for p in task], where,
                                    options, tries_after, key=f"warpdem-pack-{task[0].key}-{len(task)}-{tag}",
                                    pure=False, retries=tries_after, resources=resources)
            else:
                fut = client.submit(run_point_in_worker, task[0], str(folders[task[0].index]), where, options,
                                    key=f"warpdem-point-{task[0].key}-{tag}", pure=False, retries=tries_after,
                                    resources=resources)
            futures[fut] = task
        table = _Table(result, rows)
        done, failed = _counts(rows)
        bar = _Progress(len(rows), done + failed, progress, say)
        pending = set(futures)
        try:
            while pending:
                try:
                    finished, pending = wait(pending, timeout=2.0, return_when="FIRST_COMPLETED")
                except TimeoutError:
                    finished = set()
                for fut in finished:
                    task = futures[fut]
                    try:
                        got = fut.result()
                        outcomes = got if len(task) > 1 else [got]  # a pack's list, a point's own
                    except (PointFailed, FutureCancelledError) as exc:
                        outcomes = [{"error": str(exc)}] * len(task)
                    except Exception as exc:  # a worker that died too often (KilledWorker), a lost task
                        outcomes = [{"error": f"{type(exc).__name__}: {' '.join(str(exc).split())}"}] * len(task)
                    for p, one in zip(task, outcomes):
                        _outcome(rows, p, folders[p.index], one, say)
                done, failed = _counts(rows)
                running = _running(client, {fut.key for fut in pending})
                bar.update(done, failed, running, finished=sum(len(futures[f]) for f in finished))
                if finished:
                    table.write()
        finally:
            bar.close()
            for fut in pending:
                fut.cancel()
    finally:
        if own_client is not None:
            own_client.close()
        if cluster is not None:
            cluster.close()


def _workers_info(client: Any) -> dict:
    """The scheduler's record of every worker (address -> info with ``resources``)."""
    try:
        return client.scheduler_info(n_workers=-1)["workers"]
    except TypeError:  # a distributed that lists every worker without being asked
        return client.scheduler_info()["workers"]


def _running(client: Any, keys: set) -> int:
    """How many of the tasks ``keys`` workers are running now: those they hold, at most one per
    worker thread (a worker may hold more than it runs)."""
    try:
        held = {w: sum(1 for k in ks if k in keys) for w, ks in client.processing().items()}
        threads = client.nthreads()
        return sum(min(n, threads.get(w, n)) for w, n in held.items())
    except Exception:  # the scheduler is going away: no count to give
        return 0
