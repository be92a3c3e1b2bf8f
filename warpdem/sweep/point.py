"""One point of a sweep, run where a worker runs it: :func:`run_point`.

The point's folder holds the run folder of its experiment (:mod:`warpdem.run`) and
``point.json``: the point's values and overrides, its hash, the engine it is keyed by, its
status (``running``, ``complete``, ``failed``), the error of the last failed try and the number
of tries. A failure is raised again as :class:`PointFailed` (one line, picklable), so that the
executor (Dask's ``retries``) tries the point again.
"""
from __future__ import annotations

import json
import os
import socket
import time
import traceback
from pathlib import Path
from typing import Any

from .spec import Point, engine_record

__all__ = ["POINT_FILE", "PointFailed", "point_finished", "point_started", "read_point_file", "run_alone",
           "run_pack", "run_pack_in_worker", "run_point", "run_point_in_worker", "task_device"]

POINT_FILE = "point.json"
"""The point's own record in its folder, beside the run's files."""


class PointFailed(RuntimeError):
    """A point's run raised: the message names the exception type and says what it said."""


def read_point_file(folder: Path) -> dict:
    """The ``point.json`` of ``folder`` (empty when missing or unreadable)."""
    try:
        rec = json.loads((Path(folder) / POINT_FILE).read_text())
    except (OSError, ValueError):
        return {}
    return rec if isinstance(rec, dict) else {}


def _write_point_file(folder: Path, rec: dict) -> None:
    from ..io.run_folder import write_json

    folder.mkdir(parents=True, exist_ok=True)
    write_json(folder / POINT_FILE, rec)


def task_device(device: str) -> str:
    """The Warp device a worker runs ``device`` on: ``cuda`` is the worker's first visible GPU
    (``cuda:0``; a worker pinned by ``CUDA_VISIBLE_DEVICES`` sees only its own)."""
    return "cuda:0" if device == "cuda" else device


def point_started(point: Point, folder: Path) -> dict[str, Any]:
    """Record in ``folder``'s ``point.json`` that ``point`` starts a try here (status
    ``running``); returns the record's fields for :func:`point_finished`."""
    rec = read_point_file(folder)
    attempts = int(rec.get("attempts", 0)) + 1 if rec.get("key") == point.key else 1
    base = {"index": point.index, "label": point.label, "values": point.values, "overrides": list(point.overrides),
            "key": point.key, "engine": engine_record(), "attempts": attempts,
            "worker": f"{socket.gethostname()}:{os.getpid()}", "started": time.strftime("%Y-%m-%dT%H:%M:%S")}
    _write_point_file(folder, {**base, "status": "running", "error": None})
    return base


def point_finished(folder: Path, base: dict[str, Any], action: str) -> None:
    """Record in ``point.json`` that the try :func:`point_started` began is complete."""
    _write_point_file(folder, {**base, "status": "complete", "error": None, "action": action,
                               "finished": time.strftime("%Y-%m-%dT%H:%M:%S")})


def run_point(point: Point, folder: str | os.PathLike, device: str, run_options: dict[str, Any]) -> dict[str, Any]:
    """Run ``point`` into ``folder`` on ``device`` (or reuse or resume the run there,
    :func:`~warpdem.sweep.folder.run_in_folder`) and return what the table needs: ``action``
    (``ran``, ``resumed``, ``reused``), ``metrics``, ``device``, ``particle_count``,
    ``wall_time_s``, ``metrics_error``, ``attempts`` and ``worker``. Raises
    :class:`PointFailed` when the run raises (recorded in ``point.json`` first)."""
    from ..run import EXPERIMENT_BUILDERS
    from .folder import run_in_folder

    folder = Path(folder)
    base = point_started(point, folder)
    attempts, worker = base["attempts"], base["worker"]
    messages: list[str] = []
    try:
        done = run_in_folder(lambda: EXPERIMENT_BUILDERS[point.builder](point.config), folder, task_device(device),
                             run_options, log=messages.append)
    except BaseException as exc:  # every failure is the point's; the sweep goes on
        text = " ".join(str(exc).split()) or type(exc).__name__
        error = f"{type(exc).__name__}: {text}"
        _write_point_file(folder, {**base, "status": "failed", "error": error,
                                   "traceback": traceback.format_exc(limit=8), "log": messages[-20:],
                                   "finished": time.strftime("%Y-%m-%dT%H:%M:%S")})
        if isinstance(exc, KeyboardInterrupt):
            raise
        raise PointFailed(error) from None
    rec = done.record
    point_finished(folder, base, done.action)
    return {"action": done.action, "metrics": done.metrics, "device": rec.get("device"),
            "particle_count": rec.get("particle_count"), "wall_time_s": rec.get("wall_time_s"),
            "metrics_error": done.metrics_error, "attempts": attempts, "worker": worker}


def run_pack(points: list[Point], folders: list[str | os.PathLike], device: str, run_options: dict[str, Any],
             tries_after: int = 0, log: Any = None) -> list[dict[str, Any]]:
    """Run ``points`` as worlds of one model on ``device``, each into its folder
    (:func:`warpdem.run.run_worlds`; the points pack: :func:`warpdem.run.world_batches` grouped
    them). Where the worlds cannot run together (materials the pack key does not tell apart, a
    solver failure: which world went wrong is not known), each point runs alone
    (:func:`run_point`, ``tries_after`` more tries when it fails). Returns each point's outcome,
    in order: what :func:`run_point` returns, or ``{"error": ...}`` for a point that failed."""
    from ..errors import ConfigError, SimulationError
    from ..run import EXPERIMENT_BUILDERS, run_worlds
    from .folder import world_options

    say = log if log is not None else (lambda _msg: None)
    folders = [Path(f) for f in folders]
    bases = [point_started(p, f) for p, f in zip(points, folders)]
    try:
        done = run_worlds([EXPERIMENT_BUILDERS[p.builder](p.config) for p in points], folders,
                          device=task_device(device), overwrite=True, log=say, **world_options(run_options))
    except (ConfigError, SimulationError) as exc:
        say(f"sweep: points {', '.join(str(p.index) for p in points)} did not run together as worlds ({exc}); "
            f"they run one by one")
        return [run_alone(p, f, device, run_options, tries_after, say) for p, f in zip(points, folders)]
    out = []
    for folder, base, r in zip(folders, bases, done):
        point_finished(folder, base, "ran")
        out.append({"action": "ran", "metrics": r.metrics, "device": r.device, "particle_count": r.particle_count,
                    "wall_time_s": r.wall_time, "metrics_error": r.metrics_error, "attempts": base["attempts"],
                    "worker": base["worker"]})
    return out


def run_alone(point: Point, folder: str | os.PathLike, device: str, run_options: dict[str, Any], tries_after: int,
              log: Any = None) -> dict[str, Any]:
    """:func:`run_point` with ``tries_after`` more tries, each failed try said to ``log``;
    ``{"error": ...}`` (the last try's) when every try failed."""
    for attempt in range(tries_after + 1):
        try:
            return run_point(point, folder, device, run_options)
        except PointFailed as exc:
            error = str(exc)
            if log is not None:
                log(f"sweep: point {point.index} ({point.label}) failed (try {attempt + 1} of {tries_after + 1}): "
                    f"{exc}")
    return {"error": error}


def _quiet_warp() -> None:
    """Silence Warp's banner and module-load lines in a worker process of a cluster (every
    worker would print them into the driver's terminal)."""
    import warp as wp

    wp.config.quiet = True
    if hasattr(wp, "LOG_WARNING") and hasattr(wp.config, "log_level"):
        wp.config.log_level = max(wp.config.log_level, wp.LOG_WARNING)


def run_point_in_worker(point: Point, folder: str | os.PathLike, device: str,
                        run_options: dict[str, Any]) -> dict[str, Any]:
    """:func:`run_point` in a worker process of a cluster."""
    _quiet_warp()
    return run_point(point, folder, device, run_options)


def run_pack_in_worker(points: list[Point], folders: list[str], device: str, run_options: dict[str, Any],
                       tries_after: int) -> list[dict[str, Any]]:
    """:func:`run_pack` in a worker process of a cluster."""
    _quiet_warp()
    return run_pack(points, folders, device, run_options, tries_after)
