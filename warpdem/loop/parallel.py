"""The trace's signatures on a Dask cluster: one task per candidate, and one per pair run
together.

Each candidate's signature (:func:`warpdem.loop.trace.signature`: every condition run at each
of its levels and seeds, or at each point of its Morris design for a candidate of several
parameters) is one task, run in a worker process of a Dask cluster -- one of this
machine (:func:`warpdem.sweep.execute.local_cluster`: ``workers`` processes of one thread on
the CPU, or ``workers`` of them dealt round the GPUs, each pinned to its GPU and declaring the
worker resource ``GPU = 1``), or an existing one (a scheduler address or scheduler file). The
runs go into the same run folders as one after another (``out_dir/runs``, keyed by the scene's
values, reused by a later call) and the bed cache is shared (beds are written atomically), so
the signatures, and the ranking from them, are the same as the sequential trace's. The
baseline the signatures read runs before, in this process. The pairs the trace runs together
(:func:`warpdem.loop.trace.interacting_pair`, one setting each at the corner of two candidates'
levels) go to the cluster the same way once the signatures are in (:func:`map_pairs`).

A candidate the scene refuses in a worker is tried again here after the others: two candidates
whose settings run the same scene at the same time cannot write one run folder at once (the
second finds it locked), and the try here -- its finished runs reused -- gives what one after
another gives.
"""
from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from ..errors import ConfigError
from ..validation.measured import MeasuredData
from ..validation.validate import ValidationResult
from .candidates import Candidate

if TYPE_CHECKING:
    from .trace import PairSignature, Signature

__all__ = ["check_workers", "map_pairs", "map_signatures"]


def check_workers(workers: int | None, scheduler: str | None) -> bool:
    """Whether the signatures run on Dask: ``workers`` (worker processes of a cluster of this
    machine; None or 1: one after another in this process) or ``scheduler`` (an existing
    cluster's address or scheduler file) given. Raises :class:`ConfigError` for a bad value, or
    where dask.distributed is not installed -- checked before anything runs."""
    from ..sweep import execute

    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ConfigError(f"workers = {workers!r}: must be a whole number >= 1 (None or 1: one after another)")
    if scheduler is not None and (not isinstance(scheduler, str) or not scheduler.strip()):
        raise ConfigError(f"scheduler = {scheduler!r}: must be a Dask scheduler address or scheduler file")
    parallel = scheduler is not None or (workers is not None and workers > 1)
    if parallel and not execute._has_dask():
        what = f"scheduler = {scheduler!r}" if scheduler is not None else f"workers = {workers}"
        raise ConfigError(f"{what}: the signatures in parallel need dask.distributed "
                          f"(pip install 'warpdem[sweep]'); without it, leave workers at None or 1")
    return parallel


def _in_worker(fn: Callable[..., Any], args: tuple, options: dict[str, Any]) -> tuple[Any, list[str]]:
    """``fn(*args, **options)`` in a worker process, with the messages of its runs (given to the
    caller's log there)."""
    import warp as wp

    # every worker would print Warp's banner and module-load lines into the caller's terminal
    wp.config.quiet = True
    if hasattr(wp, "LOG_WARNING") and hasattr(wp.config, "log_level"):
        wp.config.log_level = max(wp.config.log_level, wp.LOG_WARNING)
    messages: list[str] = []
    return fn(*args, log=messages.append, **options), messages


def _on_dask(fn: Callable[..., Any], tasks: Sequence[tuple[str, tuple]], what: str, *, device: str,
             workers: int | None, scheduler: str | None, log: Callable[[str], None] | None,
             options: dict[str, Any]) -> list[Any]:
    """``fn(*args, device=..., **options)`` for each ``(name, args)`` of ``tasks``, one Dask task
    each, on the cluster at ``scheduler`` or else on a cluster of this machine of ``workers``
    worker processes (at most one per task); what each returns, in the order of ``tasks``. The
    messages of each task's runs go to ``log`` (default print) when it finishes. An error in a
    task stops every other and is raised here."""
    from distributed import Client, as_completed

    from ..sweep.execute import _connect, _workers_info, local_cluster

    if not tasks:
        return []
    say = log if log is not None else (lambda msg: print(msg, flush=True))
    cluster = client = None
    futures: dict[Any, int] = {}
    pending: set[Any] = set()
    try:
        if scheduler is not None:
            client = _connect(scheduler)
        else:
            cluster = local_cluster(device, min(workers or 1, len(tasks)))
            client = Client(cluster)
        gpu = device.startswith("cuda")
        resources = None
        if gpu and any("GPU" in (w.get("resources") or {}) for w in _workers_info(client).values()):
            resources = {"GPU": 1}
        where = "cuda:0" if gpu and cluster is not None else device  # a worker of ours sees its own GPU only
        say(f"trace: {len(tasks)} {what} on Dask (dashboard {client.dashboard_link})")
        for i, (name, args) in enumerate(tasks):
            fut = client.submit(_in_worker, fn, args, {**options, "device": where}, pure=False, resources=resources,
                                key=f"warpdem-{fn.__name__}-{i}-{name}-{os.urandom(4).hex()}")
            futures[fut] = i
        pending = set(futures)
        out: list[Any] = [None] * len(tasks)
        for done, fut in enumerate(as_completed(list(futures)), start=1):
            pending.discard(fut)
            i = futures[fut]
            out[i], messages = fut.result()
            for m in messages:
                say(f"{tasks[i][0]}: {m}")
            done_word = out[i].split(":", 1)[0] if isinstance(out[i], str) else "done"
            say(f"trace: {tasks[i][0]}: {done_word} ({done}/{len(tasks)})")
    finally:  # an error or an interrupt: the other tasks stop
        for fut in pending:
            fut.cancel()
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    return out


def map_signatures(data: MeasuredData, candidates: Sequence[Candidate], baseline: ValidationResult, *,
                   scene_set: str, device: str, out_dir: str | os.PathLike, seeds: Sequence[int] = (),
                   workers: int | None = None, scheduler: str | None = None,
                   log: Callable[[str], None] | None = None, sensitivity_trajectories: int | None = None,
                   **validate_options: Any) -> list[Signature | str]:
    """The signature of each of ``candidates`` (:func:`~warpdem.loop.trace.signature` with
    these arguments), one Dask task each, on the cluster at ``scheduler`` (an address such as
    ``tcp://host:8786``, or a scheduler file) or else on a cluster of this machine of
    ``workers`` worker processes (at most one per candidate). Returns, in the order of
    ``candidates``, the :class:`~warpdem.loop.trace.Signature` or the reason it was skipped:
    ``"not applicable: ..."`` or ``"the scene refuses it: ..."``. The messages of each
    candidate's runs go to ``log`` (default print) when it finishes. An error other than those
    (a run interrupted, a worker lost too often) stops every task and is raised here.
    ``sensitivity_trajectories``: the Morris trajectories of a candidate of two or more parameters
    (default :data:`~warpdem.loop.trace.SENSITIVITY_TRAJECTORIES`), checked before anything runs."""
    from .trace import REFUSED, SENSITIVITY_TRAJECTORIES, check_sensitivity_trajectories, signature_or_skip

    check_workers(workers, scheduler)
    trajectories = check_sensitivity_trajectories(SENSITIVITY_TRAJECTORIES if sensitivity_trajectories is None
                                                  else sensitivity_trajectories)
    options = dict(scene_set=scene_set, out_dir=out_dir, seeds=list(seeds), sensitivity_trajectories=trajectories,
                   **validate_options)
    out = _on_dask(signature_or_skip, [(c.name, (data, c, baseline)) for c in candidates], "signatures",
                   device=device, workers=workers, scheduler=scheduler, log=log, options=options)
    refused = []
    for i, value in enumerate(out):
        if isinstance(value, str) and value.startswith(REFUSED):
            refused.append(i)
        elif not isinstance(value, str):
            value.candidate = candidates[i]  # the caller's object, not the worker's copy
    for i in refused:  # see the module docstring: a folder another task held, or a real refusal
        out[i] = signature_or_skip(data, candidates[i], baseline, device=device, log=log, **options)
    return out


def map_pairs(data: MeasuredData, pairs: Sequence[tuple[Signature, Signature]], baseline: ValidationResult, *,
              scene_set: str, device: str, out_dir: str | os.PathLike, seeds: Sequence[int] = (),
              workers: int | None = None, scheduler: str | None = None, log: Callable[[str], None] | None = None,
              **validate_options: Any) -> list[PairSignature]:
    """:func:`~warpdem.loop.trace.interacting_pair` of each ``(first, second)`` of ``pairs``, one
    Dask task each, on the cluster of ``scheduler`` or ``workers`` (as :func:`map_signatures`);
    the :class:`~warpdem.loop.trace.PairSignature` of each, in the order of ``pairs``, holding the
    caller's signatures. Each pair runs a setting of its own (two candidates switched on
    together), so no two tasks share a run folder."""
    from .trace import PairSignature, interacting_pair

    check_workers(workers, scheduler)
    options = dict(scene_set=scene_set, out_dir=out_dir, seeds=list(seeds), **validate_options)
    tasks = [(f"{a.candidate.name} + {b.candidate.name}", (data, a, b, baseline)) for a, b in pairs]
    out = _on_dask(interacting_pair, tasks, "pairs run together", device=device, workers=workers,
                   scheduler=scheduler, log=log, options=options)
    # made again from what was measured, around the caller's signatures, not the worker's copies
    return [PairSignature(a, b, ps.corner, ps.corner_delta, ps.runs, ps.spread) for ps, (a, b) in zip(out, pairs)]
