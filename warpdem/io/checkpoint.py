"""Checkpoints: the complete :class:`~warpdem.State` (and the solver's own scalars) on disk.

What is saved is found by inspection, so arrays the engine adds later are picked up without
changing this module:

- every ``wp.array`` attribute (copied to the host; arrays of Warp structs become structured
  numpy arrays) with its Warp shape, restored onto the array of the fresh object's dtype and
  device (in place when the shape is unchanged, replaced when it grew, e.g. the contact list);
- every ``np.ndarray`` attribute;
- every scalar attribute (``bool``, ``int``, ``float``, ``str``, ``None``: ``time``,
  ``step_count``, ``half_list``, the solver's ``_dt_checked``, ...). Floats are stored as
  float64 and come back bit for bit.

Anything else (the model, the solver's cell grid, captured graphs, dictionaries of timings) is
not state and is left alone: the grid is rebuilt from the positions whenever the list is.

A checkpoint is one ``.npz`` file (``allow_pickle=False``), written to a temporary file in the
same folder, flushed to disk and renamed over, so a process killed while writing never leaves a
damaged latest checkpoint. :func:`write_checkpoint` keeps the newest ``keep`` files.
"""
from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import warp as wp

# /2: positions are stored with their radii (State.particle_sphere); a half list is owned by
# parity (warpdem.model.lists_pair), not by the lower index; /3: bonds in rows (State.bond,
# bond_slice_start), held once where pairs are evaluated once, their state 32 bytes
FORMAT = "warpdem-checkpoint/3"
_NAME = re.compile(r"^step_(\d{12})\.npz$")
_SCALARS = (bool, int, float, str, np.bool_, np.integer, np.floating)


class CheckpointError(RuntimeError):
    """A checkpoint cannot be read or does not fit the object it is restored into."""


def _scalar(v: Any) -> Any:
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating):
        return float(v)
    return v


def _host_copy(a: wp.array) -> np.ndarray:
    # On the CPU .numpy() is a view of live memory: copy it.
    return np.array(a.numpy(), copy=True)


def capture(obj: Any, skip: tuple[str, ...] = ()) -> tuple[dict[str, np.ndarray], dict]:
    """Snapshot of ``obj``'s arrays and scalars: ``(arrays, meta)``. Reads ``obj`` only."""
    arrays: dict[str, np.ndarray] = {}
    meta: dict = {"arrays": {}, "scalars": {}}
    for name, value in vars(obj).items():
        if name in skip:
            continue
        if isinstance(value, wp.array):
            if not value.is_contiguous:
                raise CheckpointError(f"{type(obj).__name__}.{name}: non-contiguous arrays cannot be saved")
            arrays[name] = _host_copy(value)
            meta["arrays"][name] = {"kind": "warp", "shape": list(value.shape)}
        elif isinstance(value, np.ndarray) and value.dtype != object:
            arrays[name] = np.array(value, copy=True)
            meta["arrays"][name] = {"kind": "numpy"}
        elif value is None or isinstance(value, _SCALARS):
            meta["scalars"][name] = _scalar(value)
    return arrays, meta


def restore(obj: Any, arrays: dict[str, np.ndarray], meta: dict, strict: bool = True) -> None:
    """Put a :func:`capture` snapshot back into ``obj`` (a fresh object of the same kind, on any
    device). With ``strict``, an array of ``obj`` absent from the snapshot (or the reverse) is
    an error: the checkpoint was written by a different version of the engine."""
    kind = type(obj).__name__
    saved = meta["arrays"]
    if strict:
        present = {n for n, v in vars(obj).items() if isinstance(v, wp.array)}
        missing = sorted(present - {n for n, i in saved.items() if i["kind"] == "warp"})
        if missing:
            raise CheckpointError(f"checkpoint has no {kind} array(s) {missing}: written by another version?")
    for name, info in saved.items():
        data = arrays[name]
        current = getattr(obj, name, None)
        if info["kind"] == "warp":
            if not isinstance(current, wp.array):
                if strict:
                    raise CheckpointError(f"checkpoint array {kind}.{name} has no counterpart here")
                continue
            shape = tuple(info["shape"])
            try:
                new = wp.array(data, dtype=current.dtype, shape=shape, device=current.device)
            except Exception as exc:  # Warp raises RuntimeError/ValueError on a dtype/shape mismatch
                raise CheckpointError(f"checkpoint array {kind}.{name} (shape {list(data.shape)}) does not fit "
                                      f"this engine's {wp.types.type_repr(current.dtype)} array ({exc})") from None
            if tuple(current.shape) == shape:
                current.assign(new)  # in place: anything holding the array sees the restored data
            else:
                setattr(obj, name, new)
        else:
            setattr(obj, name, np.array(data, copy=True))
    for name, value in meta["scalars"].items():
        setattr(obj, name, value)


@dataclass
class Checkpoint:
    """One checkpoint read back: ``state``/``solver`` snapshots as given by :func:`capture`,
    ``extra`` (JSON-able run bookkeeping) and ``extra_arrays``."""

    path: Path
    step: int
    state: tuple[dict, dict]
    solver: tuple[dict, dict]
    extra: dict = field(default_factory=dict)
    extra_arrays: dict = field(default_factory=dict)


def checkpoint_path(folder: str | os.PathLike, step: int) -> Path:
    return Path(folder) / f"step_{int(step):012d}.npz"


def list_checkpoints(folder: str | os.PathLike) -> list[Path]:
    """Checkpoint files in ``folder``, oldest first (temporary files are ignored)."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := _NAME.match(p.name))]
    return [p for _, p in sorted(found)]


def snapshot(
    step: int,
    state: Any,
    solver: Any = None,
    extra: dict | None = None,
    extra_arrays: dict[str, np.ndarray] | None = None,
) -> dict[str, np.ndarray]:
    """Host copy of everything a checkpoint holds (reads ``state`` and ``solver`` only); write
    it with :func:`write_snapshot`, possibly from another thread while the run goes on."""
    s_arrays, s_meta = capture(state)
    empty: tuple[dict, dict] = ({}, {"arrays": {}, "scalars": {}})
    # the solver's configuration belongs to the solver it is restored into (another device may
    # run other kernels); only its counters and scalars are state
    skip = ("model", *getattr(solver, "CONFIGURATION", ()))
    v_arrays, v_meta = capture(solver, skip=skip) if solver is not None else empty
    payload: dict[str, np.ndarray] = {}
    payload.update({f"state/{k}": v for k, v in s_arrays.items()})
    payload.update({f"solver/{k}": v for k, v in v_arrays.items()})
    payload.update({f"extra/{k}": np.array(v, copy=True) for k, v in (extra_arrays or {}).items()})
    meta = {"format": FORMAT, "step": int(step), "state": s_meta, "solver": v_meta, "extra": extra or {}}
    payload["meta"] = np.array(json.dumps(meta))
    return payload


def write_snapshot(folder: str | os.PathLike, payload: dict[str, np.ndarray], keep: int = 2) -> Path:
    """Write a :func:`snapshot` atomically (temporary file, fsync, rename); keep the newest
    ``keep`` checkpoints in ``folder``. Returns the path."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    step = json.loads(str(payload["meta"][()]))["step"]
    final = checkpoint_path(folder, step)
    tmp = folder / f".{final.name}.{os.getpid()}.tmp"
    try:
        with open(tmp, "wb") as f:
            np.savez(f, **payload)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, final)
    finally:
        if tmp.exists():
            tmp.unlink()
    try:  # make the rename itself durable
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass
    if keep > 0:
        for old in list_checkpoints(folder)[:-keep]:
            old.unlink(missing_ok=True)
    return final


def write_checkpoint(
    folder: str | os.PathLike,
    step: int,
    state: Any,
    solver: Any = None,
    extra: dict | None = None,
    extra_arrays: dict[str, np.ndarray] | None = None,
    keep: int = 2,
) -> Path:
    """Write ``state`` (and ``solver``) atomically as checkpoint ``step``; keep the newest
    ``keep`` checkpoints. Returns the path. Reads ``state`` and ``solver`` only."""
    return write_snapshot(folder, snapshot(step, state, solver, extra, extra_arrays), keep)


def read_checkpoint(path: str | os.PathLike) -> Checkpoint:
    """Read one checkpoint file (raises :class:`CheckpointError` if damaged)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"][()]))
            if meta.get("format") != FORMAT:
                raise CheckpointError(f"{path}: unknown checkpoint format {meta.get('format')!r}")
            parts: dict[str, dict[str, np.ndarray]] = {"state": {}, "solver": {}, "extra": {}}
            for key in z.files:
                if key == "meta":
                    continue
                group, name = key.split("/", 1)
                parts[group][name] = z[key]
    except CheckpointError:
        raise
    except Exception as exc:  # zipfile, json, KeyError, OSError ...
        raise CheckpointError(f"{path}: cannot read checkpoint ({exc})") from None
    return Checkpoint(
        path=path, step=int(meta["step"]), state=(parts["state"], meta["state"]),
        solver=(parts["solver"], meta["solver"]), extra=meta["extra"], extra_arrays=parts["extra"],
    )


def latest_checkpoint(folder: str | os.PathLike) -> Checkpoint | None:
    """The newest readable checkpoint in ``folder`` (an unreadable newest one is skipped in
    favour of the one before), or None when there is none."""
    errors = []
    for path in reversed(list_checkpoints(folder)):
        try:
            return read_checkpoint(path)
        except CheckpointError as exc:
            errors.append(str(exc))
    if errors:
        raise CheckpointError("; ".join(errors))
    return None


def restore_checkpoint(ckpt: Checkpoint, state: Any, solver: Any = None) -> None:
    """Restore ``ckpt`` into a fresh ``state`` (and ``solver``) of the same model."""
    restore(state, *ckpt.state, strict=True)
    if solver is not None:
        restore(solver, *ckpt.solver, strict=False)
