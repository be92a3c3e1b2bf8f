"""One run in a folder of its own, reused when complete and resumed when interrupted.

:func:`run_in_folder` is what a sweep's point and a validation's condition both need: a folder
that holds a complete run (``run.json`` status ``complete`` and ``metrics.json``) made by this
engine's source is read, not run again (its metrics measured again from its results where
another analysis source made them); one made by another engine's source is run again; one that
holds an interrupted or failed run is resumed from its newest checkpoint
(:func:`warpdem.run.resume`); anything else (no run, a run that cannot be resumed) is run from
the start. A folder in use by a live process is refused by the run folder's lock
(:class:`warpdem.io.run_folder.RunLock`).
"""
from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import ConfigError

__all__ = ["WORLD_OPTIONS", "FolderRun", "folder_is_complete", "read_metrics", "run_in_folder", "world_options"]

WORLD_OPTIONS = ("cache_dir", "frame_stride", "force_average", "frame_compression", "plots")
"""The run options (keywords of :func:`warpdem.run.run_experiment`) that runs as worlds of one
model take too (:func:`warpdem.run.run_worlds`); worlds write no trajectory and keep no checkpoints."""


def world_options(run_options: Mapping[str, Any]) -> dict[str, Any]:
    """The keywords of :func:`warpdem.run.run_worlds` among ``run_options`` (:data:`WORLD_OPTIONS`)."""
    return {k: v for k, v in run_options.items() if k in WORLD_OPTIONS}


@dataclass
class FolderRun:
    """What :func:`run_in_folder` did (``action``: ``ran``, ``resumed`` or ``reused``), the
    metrics of ``metrics.json``, the run's record (``run.json``) and the error of an incomplete
    analysis (``metrics_error``)."""

    folder: Path
    action: str
    metrics: dict[str, Any] = field(default_factory=dict)
    record: dict[str, Any] = field(default_factory=dict)
    metrics_error: str | None = None


def read_metrics(folder: Path) -> dict[str, Any]:
    """The metrics of the run in ``folder`` (its ``metrics.json``)."""
    from ..io.run_folder import FILES

    return json.loads((Path(folder) / FILES["metrics_json"]).read_text())


def made_by_this_engine(record: Mapping[str, Any]) -> bool:
    """Whether the run record ``record`` (``run.json``) was made by this engine's source: its
    ``sources`` ``engine`` digest is :func:`warpdem.provenance.run_sources`'s."""
    from ..provenance import run_sources

    return (record.get("sources") or {}).get("engine") == run_sources()["engine"]


def folder_is_complete(folder: Path, log: Callable[[str], None] | None = None) -> dict | None:
    """The run record of ``folder`` when it holds a complete run with its metrics, made by this
    engine's source (``run.json`` ``sources``, :func:`warpdem.provenance.run_sources`), else
    None. A run whose metrics another analysis source made is measured again from its results
    file first (:func:`warpdem.run.metrics_from_results`), without simulating again; ``log``
    says so."""
    from ..io.run_folder import FILES, read_run_json, write_json
    from ..provenance import run_sources
    from ..run import metrics_from_results

    folder = Path(folder)
    if not (folder / FILES["run_json"]).is_file() or not (folder / FILES["metrics_json"]).is_file():
        return None
    try:
        rec = read_run_json(folder)
    except ConfigError:
        return None
    if rec.get("status") != "complete":
        return None
    now, made = run_sources(), rec.get("sources") or {}
    if not made_by_this_engine(rec):
        return None
    if made.get("analysis") != now["analysis"]:
        write_json(folder / FILES["metrics_json"], metrics_from_results(folder))
        rec["sources"] = now
        write_json(folder / FILES["run_json"], rec)
        if log is not None:
            log(f"{folder}: metrics measured again from its results (another analysis source made them)")
    return rec


def run_in_folder(experiment_of: Callable[[], Any], folder: str | Path, device: str,
                  run_options: Mapping[str, Any], *, fresh: bool = False,
                  before_run: Callable[[Path], None] | None = None,
                  log: Callable[[str], None] | None = None) -> FolderRun:
    """Run the experiment into ``folder``, or read the complete run there, or resume the
    interrupted one (``fresh``: run it again in any case).

    Args:
        experiment_of: makes the experiment (called only when it must run from the start).
        folder: the run folder.
        device: the Warp device of a new or resumed run.
        run_options: more keywords of :func:`warpdem.run.run_experiment` (``progress`` and
            ``overwrite`` are set here).
        fresh: run from the start even where the folder holds a complete run.
        before_run: called with the folder just before a run from the start (to write a file
            of one's own beside the run's).
        log: takes each message; default print.

    Raises:
        SimulationError, RunInterrupted, RunWriteFailed, ConfigError: as the run raises them.
    """
    from ..io.run_folder import read_run_json
    from ..run import resume, run_experiment

    say = log if log is not None else (lambda msg: print(msg, flush=True))
    folder = Path(folder)
    if not fresh:
        rec = folder_is_complete(folder, say)
        if rec is not None:
            return FolderRun(folder, "reused", read_metrics(folder), rec,
                             (rec.get("summary") or {}).get("metrics_error"))
    result = None
    action = "ran"
    if not fresh and (folder / "run.json").is_file():
        try:
            rec = read_run_json(folder)
        except ConfigError as exc:
            say(f"{folder}: {exc}; running it again")
            rec = None
        if rec is not None and not made_by_this_engine(rec):
            say(f"{folder}: made by another engine source; running it again")
            rec = None
        if rec is not None and "model" in rec:  # the loop started: there may be a checkpoint to go on from
            try:
                result = resume(folder, device=device, progress=False, log=say)
                action = "resumed"
            except ConfigError as exc:
                say(f"{folder}: cannot resume ({exc}); running it again")
    if result is None:
        folder.mkdir(parents=True, exist_ok=True)
        if before_run is not None:
            before_run(folder)
        options = {**dict(run_options), "progress": False, "overwrite": True}
        result = run_experiment(experiment_of(), folder, device=device, log=say, **options)
    rec = read_run_json(folder)
    return FolderRun(folder, action, dict(result.metrics), rec, result.metrics_error)
