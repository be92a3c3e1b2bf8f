"""The run loop: an experiment from its settled state to the end of its pass, with every output.

:func:`run_experiment` takes any object with the ``Experiment`` interface of
:mod:`warpdem.scenes` (``name``, ``config``, ``dt``, ``duration``, ``tool_names``,
``prepare(device, cache_dir, log) -> (model, state, solver)``, ``analysis_parameters()``,
``describe()``) and writes into one output folder::

    run.json            the run record: scene configuration, options, status, summary;
                        what ``warpdem resume DIR`` reads
    results.h5          HDF5 results (layout in :mod:`warpdem.io.hdf5`)
    trajectory.usd      USD trajectory (layout in :mod:`warpdem.io.usd`)
    forces.csv          tool forces, mean over blocks of ``force_average`` steps
    metrics.json        analysis.compute_all of the state before and after the pass
    tool_forces.png     draught / vertical / lateral force over time
    furrow_profile.png  surface across the furrow before and after the pass
    checkpoints/        the newest two checkpoints (step_<pass step>.npz)

Tool forces are recorded every step (``/tools/step_force`` in the HDF5 file); ``forces.csv``,
the plot and the force metrics use their means over blocks of ``force_average`` steps (default
1 ms), because the force fluctuates strongly from step to step.

Frames (USD and HDF5 particle data) are taken every ``frame_stride`` steps, frame 0 being the
state at the start of the pass. Frame data are copied to the host and written by one writer
thread while the solver goes on (at most a few frames queued).

Checkpoints are written every ``checkpoint_every`` steps and when the run is interrupted
(SIGINT/Ctrl-C, SIGTERM): the files are flushed first, the checkpoint is written atomically,
the files are closed and :class:`RunInterrupted` says how to resume. :func:`resume` rebuilds the
experiment from ``run.json``, restores the newest checkpoint (the complete State: contact
list, contact histories, the rebuild flag, and the solver's scalars and counters), cuts whatever the
files hold beyond it and goes on; on the CPU the result is bit-identical to an uninterrupted run.
"""
from __future__ import annotations

import importlib
import inspect
import json
import math
import os
import queue
import signal
import sys
import threading
import time as _time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import warp as wp

from .errors import ConfigError
from .solver import BoundaryLog
from .io.checkpoint import CheckpointError, latest_checkpoint, restore_checkpoint, snapshot, write_snapshot

RUN_FORMAT = "warpdem-run/1"
DEFAULT_FACTORY = "warpdem.scenes:load_scene_dict"
FILES = {
    "run_json": "run.json",
    "hdf5": "results.h5",
    "usd": "trajectory.usd",
    "forces_csv": "forces.csv",
    "metrics_json": "metrics.json",
    "plot_forces": "tool_forces.png",
    "plot_profile": "furrow_profile.png",
    "checkpoints": "checkpoints",
}
_STEP_BLOCK = 1024  # per-step tool data go to the writer in blocks of this many steps
_MAX_CHUNK = 256  # steps per Solver.advance call: signals are answered between calls


class RunInterrupted(Exception):
    """The run was stopped by a signal; its files are closed and, when ``resumable``, the
    newest checkpoint holds everything up to ``step``. ``exit_code`` is 128 + signal number."""

    def __init__(self, message: str, out_dir: Path, signum: int, step: int, resumable: bool) -> None:
        super().__init__(message)
        self.out_dir = out_dir
        self.signum = signum
        self.step = step
        self.resumable = resumable
        self.exit_code = 128 + int(signum)


@dataclass
class RunResult:
    """What a finished run wrote and measured."""

    out_dir: Path
    name: str
    status: str
    steps: int
    sim_time: float
    wall_time: float
    particle_count: int
    device: str
    files: dict[str, Path] = field(default_factory=dict)
    metrics: dict[str, Any] = field(default_factory=dict)
    metrics_error: str | None = None
    resumed_from_step: int | None = None

    def summary(self) -> str:
        rate = self.steps / self.wall_time if self.wall_time > 0 else float("nan")
        lines = [
            f"{self.name}: {self.status}, {self.steps} steps, {self.sim_time:.4g} s simulated in "
            f"{self.wall_time:.1f} s on {self.device} ({rate:.0f} steps/s, "
            f"{rate * self.particle_count:.3g} particle-steps/s)"
            + (f", resumed from step {self.resumed_from_step}" if self.resumed_from_step is not None else ""),
        ]
        m = self.metrics
        keys = [k for k in ("draught_mean_N", "vertical_force_mean_N", "lateral_force_mean_N") if k in m]
        if keys:
            lines.append("  " + ", ".join(f"{k} = {_fmt(m[k])}" for k in keys))
        if self.metrics_error:
            lines.append(f"  metrics incomplete: {self.metrics_error}")
        lines.append(f"  outputs in {self.out_dir}:")
        for key, p in self.files.items():
            lines.append(f"    {key:13s} {p}")
        return "\n".join(lines)


def _fmt(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, (int, float)) and v is not None else str(v)


# -- helpers --------------------------------------------------------------------------------
def check_device(device: str) -> str:
    """``device`` if Warp has it, else :class:`ConfigError` listing the devices there are."""
    wp.init()
    try:
        return str(wp.get_device(device))
    except Exception:
        have = ", ".join(d.alias for d in wp.get_devices())
        raise ConfigError(f"device = {device!r}: not available (devices here: {have})") from None


def _json_ready(obj: Any) -> Any:
    """NaN/inf -> None and numpy scalars -> Python, recursively (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): _json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_ready(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _json_ready(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def _write_json(path: Path, obj: Any) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(_json_ready(obj), indent=2, allow_nan=False) + "\n")
    os.replace(tmp, path)


def _read_run_json(out: Path) -> dict:
    p = out / FILES["run_json"]
    if not out.is_dir():
        raise ConfigError(f"{out}: no such directory")
    if not p.is_file():
        raise ConfigError(f"{out}: holds no warpdem run (no {FILES['run_json']})")
    try:
        rec = json.loads(p.read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{p}: cannot read ({exc})") from None
    if rec.get("format") != RUN_FORMAT:
        raise ConfigError(f"{p}: not a warpdem run record (format {rec.get('format')!r})")
    return rec


def _prepare_out_dir(out_dir: str | os.PathLike, overwrite: bool) -> Path:
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"output directory {str(out)!r}: exists and is not a directory")
    if (out / FILES["run_json"]).exists() and not overwrite:
        raise ConfigError(f"output directory {str(out)!r} already holds a run: continue it with "
                          f"`warpdem resume {out}`, or choose another --out, or pass --overwrite")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".warpdem-write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ConfigError(f"output directory {str(out)!r}: not writable ({exc.strerror or exc})") from None
    if overwrite:
        for key, name in FILES.items():
            p = out / name
            if key == "checkpoints" and p.is_dir():
                for c in p.iterdir():
                    if c.name.startswith(("step_", ".step_")):
                        c.unlink()
            elif p.is_file():
                p.unlink()
    return out


def _resolve(spec: str) -> Callable:
    mod, _, qual = spec.partition(":")
    try:
        obj: Any = importlib.import_module(mod)
        for part in qual.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"experiment factory {spec!r}: cannot import ({exc})") from None
    return obj


def _default_steps(dt: float, interval: float) -> int:
    return max(1, int(round(interval / dt)))


def _record_interval(experiment: Any) -> float:
    """The scene's ``run.record_interval_s`` when it has one, else 1 ms."""
    cfg = getattr(experiment, "config", None)
    run = cfg.get("run") if isinstance(cfg, dict) else None
    v = run.get("record_interval_s") if isinstance(run, dict) else None
    return float(v) if isinstance(v, (int, float)) and v > 0 else 1e-3


def _step_count(duration: float, dt: float) -> int:
    n = duration / dt
    return max(1, int(round(n)) if abs(n - round(n)) < 1e-6 else int(math.ceil(n)))


def _bond_counts(state: Any) -> tuple[int, int] | None:
    """(broken, formed) bonds when the state has bonds (``State.bonds_broken``,
    ``State.bond_total``), else None."""
    total, broken = getattr(state, "bond_total", None), getattr(state, "bonds_broken", None)
    if total is None or broken is None or int(total) <= 0:
        return None
    return int(broken), int(total)


def _host(a: wp.array) -> np.ndarray:
    return np.array(a.numpy(), copy=True)  # CPU .numpy() is a view of live memory


class _Writer:
    """One thread that runs every file operation in order, so that the solver is held up only
    by host copies. Errors surface at the next call from the run loop."""

    def __init__(self, background: bool) -> None:
        self.background = background
        self._error: BaseException | None = None
        if background:
            self._q: queue.Queue = queue.Queue(maxsize=4)
            self._t = threading.Thread(target=self._work, name="warpdem-writer", daemon=True)
            self._t.start()

    def _work(self) -> None:
        while True:
            item = self._q.get()
            try:
                if item is None:
                    return
                if self._error is None:
                    fn, args = item
                    fn(*args)
            except BaseException as exc:  # noqa: BLE001 - handed to the run loop
                self._error = exc
            finally:
                self._q.task_done()

    def _raise(self) -> None:
        if self._error is not None:
            err, self._error = self._error, None
            raise err

    def submit(self, fn: Callable, *args: Any) -> None:
        self._raise()
        if self.background:
            self._q.put((fn, args))
        else:
            fn(*args)

    def drain(self) -> None:
        if self.background:
            self._q.join()
        self._raise()

    def close(self) -> None:
        if self.background and self._t.is_alive():
            self._q.put(None)
            self._t.join()


class _Stop(KeyboardInterrupt):
    """Raised by the run loop itself between two steps: the state is consistent."""


class _Signals:
    """SIGINT/SIGTERM: before the loop they stop at once; inside it the first one asks the
    loop to checkpoint and stop after the current step, a second one stops at once."""

    def __init__(self) -> None:
        self.pending: int | None = None
        self.in_loop = False
        self._old: dict[int, Any] = {}

    def _handler(self, signum: int, _frame: Any) -> None:
        if self.in_loop and self.pending is None:
            self.pending = signum
            return
        raise KeyboardInterrupt(signum)

    def __enter__(self) -> _Signals:
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self._old[s] = signal.signal(s, self._handler)
        return self

    def __exit__(self, *exc: Any) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)


class _Progress:
    def __init__(self, enabled: bool, duration: float, done: float, log: Callable[[str], None]) -> None:
        self.bar = None
        self._log = log
        self._t0 = _time.perf_counter()
        self._steps0: int | None = None
        self._steps = 0
        self._last = 0.0
        self._n = 0.0
        if enabled:
            try:
                from tqdm import tqdm
            except ImportError:
                return
            self.bar = tqdm(total=round(duration, 6), initial=round(done, 6), unit="s", file=sys.stderr,
                            dynamic_ncols=True, mininterval=0.5, desc="simulated",
                            bar_format="{desc} {n:.4f}/{total:.4f} s |{bar}| {percentage:3.0f}% "
                                       "[{elapsed}<{remaining}{postfix}]")
            self._n = round(done, 6)

    def update(self, sim_done: float, steps: int, force: bool = False) -> None:
        if self.bar is None:
            return
        now = _time.perf_counter()
        if self._steps0 is None:
            self._steps0, self._t0 = steps - 1, now - 1e-9  # the first step is the one just done
        self._steps = steps
        if now - self._last < 0.25 and not force:
            return
        self._last = now
        rate = (steps - self._steps0) / max(now - self._t0, 1e-9)
        n = min(round(sim_done, 6), self.bar.total)
        self.bar.set_postfix_str(f"{rate:.0f} steps/s", refresh=False)
        self.bar.update(n - self._n)
        self._n = n

    def write(self, msg: str) -> None:
        if self.bar is not None:
            self.bar.write(msg, file=sys.stderr)
        else:
            self._log(msg)

    def close(self, sim_done: float | None = None) -> None:
        if self.bar is not None:
            if sim_done is not None and self._steps0 is not None:
                self.update(sim_done, self._steps, force=True)
            self.bar.close()
            self.bar = None


# -- the run --------------------------------------------------------------------------------
class _Run:
    def __init__(self, experiment: Any, model: Any, state: Any, solver: Any, out: Path, record: dict,
                 progress: bool, log: Callable[[str], None], background: bool, signals: _Signals) -> None:
        self.exp, self.model, self.state, self.solver = experiment, model, state, solver
        self.out, self.rec, self.log, self.signals = out, record, log, signals
        o = record["options"]
        self.dt = float(record["dt_s"])
        self.total_steps = int(record["total_steps"])
        self.frame_stride = int(o["frame_stride"])
        self.checkpoint_every = int(o["checkpoint_every"])
        self.force_average = int(o["force_average"])
        self.keep = int(o["keep_checkpoints"])
        self.mesh_names = list(model.mesh_names) if model.mesh_count else []
        self.m = len(self.mesh_names)
        self.writer = _Writer(background)
        self.want_progress = progress
        self.h5 = None
        self.usd = None
        self.pass_step = 0
        self.frames = 0
        self.start_step_count = int(record.get("start_step_count", state.step_count))
        self._buf_t = np.empty(_STEP_BLOCK, dtype=np.float64)
        self._buf_f = np.empty((_STEP_BLOCK, self.m, 3), dtype=np.float32)
        self._buf_q = np.empty((_STEP_BLOCK, self.m, 3), dtype=np.float32)
        self._nbuf = 0
        self._log = BoundaryLog(model, _STEP_BLOCK) if self.m else None
        self.bonds = _bond_counts(state)
        if self.m:
            dev = model.device
            self._pose = wp.zeros(self.m, dtype=wp.transform, device=dev)
            self._lin = wp.zeros(self.m, dtype=wp.vec3, device=dev)
            self._ang = wp.zeros(self.m, dtype=wp.vec3, device=dev)

    # -- files -------------------------------------------------------------------------------
    def _path(self, key: str) -> Path:
        return self.out / FILES[key]

    def _tool_geometry(self) -> tuple[list, list]:
        return list(self.model.mesh_vertices), list(self.model.mesh_indices)

    def _speed_max(self) -> float:
        speeds = [np.linalg.norm(s.linear_velocity) for segs in getattr(self.model, "mesh_motion", []) for s in segs]
        top = max(speeds, default=0.0)
        return float(top) if top > 0 else 1.0

    def open_new(self) -> None:
        from . import __version__
        from .io.hdf5 import ResultsFile
        from .io.usd import UsdTrajectory

        model, o = self.model, self.rec["options"]
        verts, idx = self._tool_geometry()
        particles = {
            "radius": _host(model.particle_radius).astype(np.float32),
            "tag": model.particle_tag.copy(),
            "material": _host(model.particle_material),
            "mass": model.particle_mass.copy(),
        }
        self.h5 = ResultsFile.create(
            self._path("hdf5"),
            attrs={"warpdem_version": __version__, "warp_version": wp.__version__,
                   "scene_name": self.rec["name"], "device": str(model.device), "dt_s": self.dt,
                   "frame_stride": self.frame_stride, "force_average_steps": self.force_average,
                   "total_steps": self.total_steps},
            json_attrs={"config": self.rec["config"], "model": self.rec["model"], "solver": self.rec["solver"],
                        "experiment": self.rec["experiment"], "options": o},
            tool_names=self.mesh_names, tool_vertices=verts, tool_indices=idx,
            primary_tool=self.rec["primary_tool"] or "", particles=particles,
            bonds_total=self.bonds[1] if self.bonds else None,
        )
        if o["usd"]:
            self.usd = UsdTrajectory.create(
                self._path("usd"), radii=particles["radius"], tags=particles["tag"], tool_names=self.mesh_names,
                tool_vertices=verts, tool_indices=idx, frames_per_second=1.0 / (self.frame_stride * self.dt),
                color=o["usd_color"], speed_max=self._speed_max(),
                metadata={"warpdem_version": __version__, "scene": self.rec["name"], "dt_s": self.dt,
                          "frame_stride": self.frame_stride, "time_offset_s": self.rec["start_time_s"]},
            )
        self._frame()  # frame 0: the state at the start of the pass

    def open_resume(self, ckpt: Any) -> None:
        from .io.hdf5 import ResultsFile
        from .io.usd import UsdTrajectory

        o = self.rec["options"]
        self.pass_step = int(ckpt.extra["pass_step"])
        self.frames = int(ckpt.extra["frames"])
        try:
            self.h5 = ResultsFile.reopen(self._path("hdf5"), steps=self.pass_step, frames=self.frames)
        except OSError as exc:
            raise ConfigError(f"{self._path('hdf5')}: cannot continue the results file ({exc})") from None
        if o["usd"]:
            try:
                self.usd = UsdTrajectory.reopen(self._path("usd"), self.frames, o["usd_color"], self._speed_max())
            except Exception as exc:  # pxr raises Tf.ErrorException
                raise ConfigError(f"{self._path('usd')}: cannot continue the trajectory ({exc})") from None

    def _tool_poses(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        if not self.m:
            return np.zeros((0, 3)), np.zeros((0, 4))
        self.solver.boundary_kinematics(t, self._pose, self._lin, self._ang)
        x = _host(self._pose).astype(np.float64)
        return x[:, :3], x[:, 3:7]

    def _frame(self) -> None:
        st = self.state
        pos, rot = self._tool_poses(st.time)
        frame = {
            "step": self.pass_step, "time": float(st.time), "position": _host(st.particle_q),
            "velocity": _host(st.particle_qd), "angular_velocity": _host(st.particle_omega),
            "tool_position": pos, "tool_orientation": rot,
        }
        if self.bonds:
            frame["bonds_broken"] = _bond_counts(st)[0]
        self.writer.submit(self._write_frame, frame)
        self.frames += 1

    def _write_frame(self, frame: dict) -> None:
        self.h5.append_frame(frame)
        if self.usd is not None:
            self.usd.write_frame(frame)

    def _flush_steps(self) -> None:
        k = self._nbuf
        if k:
            self.writer.submit(self.h5.append_steps, self._buf_t[:k].copy(), self._buf_f[:k].copy(),
                               self._buf_q[:k].copy())
            self._nbuf = 0

    def _sync_files(self) -> None:
        self.h5.flush()
        if self.usd is not None:
            self.usd.save()

    def _checkpoint(self) -> None:
        self._flush_steps()
        self.writer.submit(self._sync_files)  # data files first, then the checkpoint that points into them
        payload = snapshot(
            self.pass_step, self.state, self.solver,
            extra={"pass_step": self.pass_step, "frames": self.frames, "time_s": float(self.state.time)},
        )
        self.writer.submit(write_snapshot, self._path("checkpoints"), payload, self.keep)
        self._last_checkpoint = self.pass_step

    def _update_record(self, **kw: Any) -> None:
        self.rec.update(kw)
        self.rec["updated"] = _time.strftime("%Y-%m-%dT%H:%M:%S")
        _write_json(self._path("run_json"), self.rec)

    def _close_files(self, status: str) -> None:
        """Finish pending writes and close both files (idempotent)."""
        h5, usd, self.h5, self.usd = self.h5, self.usd, None, None
        try:
            self.writer.drain()
        finally:
            self.writer.close()
            try:
                if h5 is not None:
                    try:
                        h5.set_status(status, steps_completed=self.pass_step)
                    finally:
                        h5.close()
            finally:
                if usd is not None:
                    usd.close()

    # -- loop ----------------------------------------------------------------------------------
    def loop(self, resumed_from: int | None) -> RunResult:
        st, solver, dt = self.state, self.solver, self.dt
        t_start = float(self.rec["start_time_s"])
        duration = self.total_steps * dt
        bar = _Progress(self.want_progress, duration, st.time - t_start, self.log)
        self._last_checkpoint = self.pass_step if resumed_from is not None else -1
        wall0 = _time.perf_counter()
        self.signals.in_loop = True
        status = "failed"
        try:
            lo, hi = self.model.plane_count, self.model.boundary_count
            while self.pass_step < self.total_steps:
                # run up to the next frame, checkpoint or full block of step data in one call
                chunk = min(self.total_steps - self.pass_step, _STEP_BLOCK - self._nbuf, _MAX_CHUNK,
                            self.frame_stride - self.pass_step % self.frame_stride)
                if self.checkpoint_every:
                    chunk = min(chunk, self.checkpoint_every - self.pass_step % self.checkpoint_every)
                k = self._nbuf
                t = st.time
                for row in range(chunk):  # the time before each step, summed as the device sums it
                    self._buf_t[k + row] = t
                    t += dt
                before = st.step_count
                solver.advance(st, dt, chunk, self._log)
                done = st.step_count - before  # a solver may stop early (e.g. a test's interrupt hook)
                if self.m and done:
                    force, torque = solver.reaction_log(self._log, done)
                    self._buf_f[k:k + done] = force[:, lo:hi]
                    self._buf_q[k:k + done] = torque[:, lo:hi]
                self.pass_step += done
                self._nbuf = k + done
                if self._nbuf == _STEP_BLOCK:
                    self._flush_steps()
                if self.pass_step % self.frame_stride == 0:
                    self._frame()
                if self.checkpoint_every and self.pass_step % self.checkpoint_every == 0 \
                        and self.pass_step < self.total_steps:
                    self._checkpoint()
                bar.update(st.time - t_start, self.pass_step)
                if self.signals.pending is not None:
                    raise _Stop(self.signals.pending)
            self._flush_steps()
            self.writer.drain()
            status = "complete"
        except KeyboardInterrupt as exc:
            signum = int(exc.args[0]) if exc.args and isinstance(exc.args[0], int) else int(signal.SIGINT)
            self.signals.in_loop = False
            bar.close()
            orderly = isinstance(exc, _Stop)  # else: stopped inside a step, the state is not consistent
            try:
                if orderly and self._last_checkpoint != self.pass_step:
                    self._checkpoint()  # keep everything done so far
                self.writer.drain()
            except BaseException as err:  # noqa: BLE001 - report; the files still get closed
                self.log(f"warpdem: could not finish writing at the interrupt ({err!r})")
            status = "interrupted"
            self._close_files(status)
            ckpt = latest_checkpoint(self._path("checkpoints"))
            wall = float(self.rec.get("wall_time_s", 0.0)) + _time.perf_counter() - wall0
            self._update_record(status=status, steps_completed=self.pass_step, wall_time_s=wall,
                                last_checkpoint_step=None if ckpt is None else ckpt.step)
            name = signal.Signals(signum).name
            msg = (f"interrupted by {name} at step {self.pass_step}/{self.total_steps} "
                   f"(t = {st.time:.6g} s); the files in {self.out} are closed. ")
            if ckpt is None:
                msg += "No checkpoint was written: start the run again."
            else:
                msg += (f"The newest checkpoint is at step {ckpt.step}. "
                        f"Resume with: warpdem resume {self.out}")
            raise RunInterrupted(msg, self.out, signum, self.pass_step, ckpt is not None) from None
        finally:
            self.signals.in_loop = False
            bar.close(st.time - t_start)
            if status == "failed":
                try:
                    self._close_files("failed")
                finally:
                    self._update_record(status="failed", steps_completed=self.pass_step)
        wall = _time.perf_counter() - wall0
        try:
            return self._finish(wall, resumed_from)
        except BaseException:
            try:
                self._close_files("failed")
            finally:
                self._update_record(status="failed", steps_completed=self.pass_step)
            raise

    # -- end of the run -------------------------------------------------------------------------
    def _finish(self, wall: float, resumed_from: int | None) -> RunResult:
        from .io.csv import write_forces_csv
        from .io.hdf5 import block_means

        st, model = self.state, self.model
        files = {k: self._path(k) for k in ("run_json", "hdf5")}
        if self.usd is not None:
            files["usd"] = self._path("usd")
        after = _host(st.particle_q)
        radii = _host(model.particle_radius)
        tags = model.particle_tag
        bonds = _bond_counts(st) if self.bonds else None
        self.h5.write_final(self.pass_step, st.time, {
            "position": after, "velocity": _host(st.particle_qd), "angular_velocity": _host(st.particle_omega)},
            **({"bonds_broken": bonds[0], "bonds_total": bonds[1]} if bonds else {}))
        before = self.h5.frame0_position()
        t, f, q = block_means(*self.h5.step_series(), self.force_average, self.dt)
        self.h5.write_means(t, f, q, self.force_average)
        files["forces_csv"] = write_forces_csv(self._path("forces_csv"), self.mesh_names, t, f, q)

        metrics, error = self._metrics(before, after, radii, tags, t, f)
        self.h5.write_metrics(metrics)
        _write_json(self._path("metrics_json"), metrics)
        files["metrics_json"] = self._path("metrics_json")
        self._close_files("complete")

        files.update(self._plots(before, after, radii, t, f))
        wall_total = float(self.rec.get("wall_time_s", 0.0)) + wall
        result = RunResult(
            out_dir=self.out, name=self.rec["name"], status="complete", steps=self.pass_step,
            sim_time=self.pass_step * self.dt, wall_time=wall_total, particle_count=model.particle_count,
            device=str(model.device), files=files, metrics=metrics, metrics_error=error,
            resumed_from_step=resumed_from,
        )
        self._update_record(status="complete", steps_completed=self.pass_step, wall_time_s=wall_total,
                            summary={"metrics_error": error, "files": {k: str(p) for k, p in files.items()},
                                     "steps_per_s": self.pass_step / wall_total if wall_total else None})
        return result

    def _params(self) -> dict:
        try:
            return dict(self.exp.analysis_parameters())
        except Exception as exc:  # noqa: BLE001 - reported with the metrics
            self.log(f"warpdem: analysis parameters unavailable ({exc})")
            return {}

    def _metrics(self, before, after, radii, tags, t, f) -> tuple[dict, str | None]:
        primary = self.rec["primary_tool"]
        return compute_metrics(self._params(), before, after, radii, tags, t, f, self.mesh_names,
                               primary, _bond_counts(self.state) if self.bonds else None, self.log)

    def _plots(self, before, after, radii, t, f) -> dict[str, Path]:
        from . import plots

        out: dict[str, Path] = {}
        try:
            if self.m and len(t):
                out["plot_forces"] = plots.plot_tool_forces(self._path("plot_forces"), t, f, self.mesh_names,
                                                            self.force_average * self.dt)
            from .analysis import furrow_profile

            params = self._params()
            if "y_edges" in params and "x_range" in params:
                accepted = inspect.signature(furrow_profile).parameters
                kw = {k: v for k, v in params.items() if k in accepted and k not in ("y_edges", "x_range")}
                prof = furrow_profile(before, radii, after, radii, params["y_edges"], params["x_range"], **kw)
                out["plot_profile"] = plots.plot_furrow_profile(self._path("plot_profile"), prof)
        except ConfigError as exc:
            self.log(f"warpdem: warning: plots skipped ({exc})")
        except (ValueError, TypeError) as exc:
            self.log(f"warpdem: warning: a plot failed ({exc})")
        return out


def compute_metrics(
    params: dict,
    before: np.ndarray,
    after: np.ndarray,
    radii: np.ndarray,
    tags: np.ndarray,
    t: np.ndarray,
    f: np.ndarray,
    tool_names: list[str],
    primary: str,
    bonds: tuple[int, int] | None = None,
    log: Callable[[str], None] = lambda msg: None,
) -> tuple[dict, str | None]:
    """The metrics of a pass (``metrics.json``): :func:`warpdem.analysis.compute_all` of the
    particles before and after it with the experiment's analysis parameters, the primary tool's
    force statistics, and every other tool's. ``t`` (s) and ``f`` (N, (T, tools, 3)) are the
    block-mean tool forces; ``bonds`` is (broken, total). Returns (metrics, first error)."""
    from .analysis import compute_all, tool_force_statistics

    accepted = inspect.signature(compute_all).parameters
    dropped = sorted(k for k in params if k not in accepted)
    if dropped:
        log(f"warpdem: analysis parameters not used by compute_all: {dropped}")
    params = {k: v for k, v in params.items() if k in accepted}
    i = tool_names.index(primary) if primary in tool_names else 0
    if tool_names and len(t):
        params.setdefault("time", t)
        params.setdefault("force", f[:, i])
    if params.get("seed_zone") is not None:
        params.setdefault("original_layers", tags)
    if bonds is not None:
        params.setdefault("broken_bonds", bonds[0])
        params.setdefault("total_bonds", bonds[1])
    window = params.get("force_window")
    if window is not None and len(t):
        # the last sample ends up to one block before the end of the pass: keep the window
        # inside the series (the statistics are over the samples inside it anyway)
        w0, w1 = max(float(window[0]), float(t[0])), min(float(window[1]), float(t[-1]))
        if w1 > w0:
            window = params["force_window"] = (w0, w1)
    error = None
    metrics: dict = {}
    try:
        metrics = compute_all(before, radii, after, radii, **params)
    except (ValueError, TypeError) as exc:
        error = f"compute_all: {exc}"
    if window is not None and len(t):
        for j, name in enumerate(tool_names):
            if j == i:
                continue
            try:
                stats = tool_force_statistics(t, f[:, j], window)
                metrics.update({f"{name}_{k}": v for k, v in stats.items()})
            except ValueError as exc:
                error = error or f"tool_force_statistics({name}): {exc}"
    if error:
        log(f"warpdem: warning: metrics incomplete: {error}")
    return metrics, error


def metrics_from_results(out_dir: str | os.PathLike, before_frame: int = 0, after_frame: int = -1) -> dict:
    """Recompute the metrics of a finished (or interrupted) run from its folder: the particles of
    two saved frames of ``results.h5`` (default the first and the last), the saved tool forces,
    and the analysis parameters of the recorded experiment. With the defaults on a complete run
    this gives back ``metrics.json``; other frames give the metrics part-way through the pass
    (for notebooks)."""
    from .io.hdf5 import _h5py

    out = Path(out_dir)
    rec = _read_run_json(out)
    experiment = _resolve(rec["factory"])(rec["config"])
    h5py = _h5py()
    with h5py.File(out / FILES["hdf5"], "r") as h5:
        frames = h5["frames/position"]
        before = np.asarray(frames[before_frame])
        after = np.asarray(h5["final/position"]) if after_frame == -1 and "final" in h5 else np.asarray(frames[after_frame])
        radii = np.asarray(h5["particles/radius"])
        tags = np.asarray(h5["particles/tag"])
        tools = h5["tools"]
        names = [str(n.decode() if isinstance(n, bytes) else n) for n in tools.attrs["names"]]
        primary = tools.attrs.get("primary", names[0] if names else "")
        primary = primary.decode() if isinstance(primary, bytes) else str(primary)
        t = np.asarray(tools["time"]) if "time" in tools else np.zeros(0)
        f = np.asarray(tools["force"]) if "force" in tools else np.zeros((0, len(names), 3))
        bonds = None
        if after_frame == -1 and "final" in h5 and "bonds_broken" in h5["final"].attrs:
            bonds = (int(h5["final"].attrs["bonds_broken"]), int(h5["final"].attrs["bonds_total"]))
        elif "bonds_broken" in h5["frames"]:
            d = h5["frames/bonds_broken"]
            bonds = (int(d[after_frame]), int(d.attrs.get("bonds_total", 0)))
    metrics, _ = compute_metrics(dict(experiment.analysis_parameters()), before, after, radii, tags, t, f, names,
                                 primary, bonds)
    return metrics


# -- public entry points ------------------------------------------------------------------------
def _say(log: Callable[[str], None] | None) -> Callable[[str], None]:
    return log if log is not None else (lambda msg: print(msg, flush=True))


def _check_writers(usd: bool) -> None:
    from .io.hdf5 import _h5py
    from .io.usd import _pxr

    _h5py()
    if usd:
        _pxr()


def _opening(run: _Run, fn: Callable, *args: Any) -> None:
    """Open the run's files; if that fails half way, close what was opened."""
    try:
        fn(*args)
    except BaseException:
        try:
            run._close_files("failed")
        except Exception:  # noqa: BLE001 - the first error is the one to report
            pass
        raise


def run_experiment(
    experiment: Any,
    out_dir: str | os.PathLike,
    *,
    device: str = "cpu",
    frame_stride: int | None = None,
    checkpoint_every: int | None = None,
    force_average: int | None = None,
    usd: bool = True,
    usd_color: str = "tag",
    progress: bool = True,
    overwrite: bool = False,
    cache_dir: str | os.PathLike | None = None,
    factory: str | None = None,
    keep_checkpoints: int = 2,
    background_writes: bool = True,
    log: Callable[[str], None] | None = None,
) -> RunResult:
    """Run ``experiment`` on ``device`` and write every output into ``out_dir``.

    Args:
        frame_stride: steps between frames (USD and HDF5 particle data); default 10 ms of
            simulated time.
        checkpoint_every: steps between checkpoints; default a tenth of the run; 0 = only when
            interrupted.
        force_average: steps per force sample in forces.csv and the force metrics; default 1 ms.
        usd: write the USD trajectory (needs usd-core); ``usd_color`` "tag" or "speed".
        overwrite: replace an earlier run in ``out_dir`` (otherwise that is an error).
        cache_dir: handed to ``experiment.prepare``.
        factory: ``"module:callable"`` that rebuilds the experiment from its ``config`` for
            :func:`resume`; default ``experiment.factory`` or :data:`DEFAULT_FACTORY`.

    Raises:
        ConfigError: bad options, device or output directory (before anything runs).
        RunInterrupted: SIGINT/SIGTERM; the files are closed and the message says how to resume.
        SimulationError: the solver stopped; files are closed with status "failed".
    """
    from .io.usd import COLOR_MODES

    say = _say(log)
    dt, duration = float(experiment.dt), float(experiment.duration)
    if not (dt > 0 and math.isfinite(dt)):
        raise ConfigError(f"dt = {experiment.dt!r} s: must be > 0")
    if not (duration > 0 and math.isfinite(duration)):
        raise ConfigError(f"duration = {experiment.duration!r} s: must be > 0")
    if usd_color not in COLOR_MODES:
        raise ConfigError(f"usd colour = {usd_color!r}: must be one of {COLOR_MODES}")
    for key, v in (("frame_stride", frame_stride), ("force_average", force_average)):
        if v is not None and (int(v) != v or v < 1):
            raise ConfigError(f"{key} = {v!r} steps: must be a whole number >= 1")
    if checkpoint_every is not None and (int(checkpoint_every) != checkpoint_every or checkpoint_every < 0):
        raise ConfigError(f"checkpoint_every = {checkpoint_every!r} steps: must be a whole number >= 0")
    dev = check_device(device)
    _check_writers(usd)
    out = _prepare_out_dir(out_dir, overwrite)

    def counted_in_steps(dt: float) -> tuple[int, dict]:
        """The run's steps and the options counted in steps, for the step dt (s)."""
        total = _step_count(duration, dt)
        return total, {
            "frame_stride": int(frame_stride or _default_steps(dt, 0.01)),
            "checkpoint_every": int(max(1, math.ceil(total / 10)) if checkpoint_every is None else checkpoint_every),
            "force_average": int(force_average or _default_steps(dt, _record_interval(experiment))),
        }

    total, counted = counted_in_steps(dt)
    options = {
        "device": device,
        **counted,
        "usd": bool(usd),
        "usd_color": usd_color,
        "keep_checkpoints": int(keep_checkpoints),
        "cache_dir": None if cache_dir is None else str(cache_dir),
    }
    tool_names = list(getattr(experiment, "tool_names", []) or [])
    record = {
        "format": RUN_FORMAT,
        "name": str(experiment.name),
        "status": "preparing",
        "factory": factory or getattr(experiment, "factory", None) or DEFAULT_FACTORY,
        "config": experiment.config,
        "options": options,
        "dt_s": dt,
        "duration_s": duration,
        "total_steps": total,
        "primary_tool": tool_names[0] if tool_names else None,
        "created": _time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    _write_json(out / FILES["run_json"], record)
    with _Signals() as signals:
        try:
            say(f"{experiment.name}: preparing on {dev} ...")
            model, state, solver = experiment.prepare(device=device, cache_dir=cache_dir, log=say)
            if float(experiment.dt) != dt:  # the model's critical time step asked for a shorter one
                dt = float(experiment.dt)
                total, counted = counted_in_steps(dt)
                options.update(counted)
                record.update(dt_s=dt, total_steps=total)
            record.update(model=model.describe(), solver=solver.describe(), experiment=experiment.describe(),
                          device=str(model.device),
                          start_time_s=float(state.time), start_step_count=int(state.step_count),
                          particle_count=int(model.particle_count))
            say(f"{experiment.name}: {model.particle_count} particles, {total} steps of {dt:.4g} s "
                f"({duration:.4g} s), a frame every {options['frame_stride']} steps, "
                f"a checkpoint every {options['checkpoint_every'] or 'interrupt only'} steps")
            run = _Run(experiment, model, state, solver, out, record, progress, say, background_writes, signals)
            record["status"] = "running"
            _opening(run, run.open_new)
            _write_json(out / FILES["run_json"], record)
        except KeyboardInterrupt as exc:
            signum = int(exc.args[0]) if exc.args and isinstance(exc.args[0], int) else int(signal.SIGINT)
            record["status"] = "interrupted"
            _write_json(out / FILES["run_json"], record)
            raise RunInterrupted(f"interrupted by {signal.Signals(signum).name} before the run started; "
                                 f"nothing to resume", out, signum, 0, False) from None
        return run.loop(resumed_from=None)


def resume(
    out_dir: str | os.PathLike,
    *,
    device: str | None = None,
    progress: bool = True,
    experiment: Any = None,
    background_writes: bool = True,
    log: Callable[[str], None] | None = None,
) -> RunResult:
    """Continue the run in ``out_dir`` from its newest checkpoint (same options; ``device``
    overrides the recorded one). ``experiment`` defaults to the recorded factory applied to the
    recorded configuration. Raises :class:`ConfigError` when there is nothing to resume."""
    say = _say(log)
    out = Path(out_dir)
    rec = _read_run_json(out)
    if rec.get("status") == "complete":
        raise ConfigError(f"the run in {out} is already complete: nothing to resume")
    try:
        ckpt = latest_checkpoint(out / FILES["checkpoints"])
    except CheckpointError as exc:
        raise ConfigError(f"{out}: no readable checkpoint ({exc})") from None
    if ckpt is None or "model" not in rec:
        raise ConfigError(f"{out}: the run stopped before its first checkpoint; start it again "
                          f"(warpdem run ... --out {out} --overwrite)")
    o = rec["options"]
    device = device or o["device"]
    dev = check_device(device)
    _check_writers(o["usd"])
    if experiment is None:
        experiment = _resolve(rec["factory"])(rec["config"])
    with _Signals() as signals:
        try:
            say(f"{rec['name']}: resuming from step {ckpt.step}/{rec['total_steps']} on {dev} ...")
            model, state, solver = experiment.prepare(device=device, cache_dir=o.get("cache_dir"), log=say)
            if _json_ready(model.describe()) != rec["model"]:
                raise ConfigError(f"{out}: the scene no longer builds the model this run used (Model.describe() "
                                  f"differs); cannot resume")
            try:
                restore_checkpoint(ckpt, state, solver)
            except CheckpointError as exc:
                raise ConfigError(f"{ckpt.path}: {exc}") from None
            rec["device"] = str(model.device)
            run = _Run(experiment, model, state, solver, out, rec, progress, say, background_writes, signals)
            _opening(run, run.open_resume, ckpt)
            rec["status"] = "running"
            rec.setdefault("resumes", []).append({"from_step": ckpt.step, "device": str(model.device),
                                                  "solver": solver.describe(),
                                                  "at": _time.strftime("%Y-%m-%dT%H:%M:%S")})
            _write_json(out / FILES["run_json"], rec)
        except KeyboardInterrupt as exc:
            signum = int(exc.args[0]) if exc.args and isinstance(exc.args[0], int) else int(signal.SIGINT)
            raise RunInterrupted(f"interrupted by {signal.Signals(signum).name} while resuming; nothing changed: "
                                 f"resume again with: warpdem resume {out}", out, signum, ckpt.step, True) from None
        return run.loop(resumed_from=ckpt.step)
