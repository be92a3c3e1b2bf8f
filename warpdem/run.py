"""Running an experiment from its settled state to the end of its pass, with every output.

:func:`run_experiment` takes any object with the ``Experiment`` interface of
:mod:`warpdem.scenes` (``name``, ``config``, ``dt`` (s; read again after ``prepare``, which may
shorten it), ``duration`` (s), ``tool_names`` (the first is the tool the metrics use),
``prepare(device, cache_dir, log) -> (model, state, solver)``, ``analysis_parameters()``,
``describe()``; optional ``record_interval_s`` (s), ``builder_name`` and ``pass_metrics`` (the
signature of :func:`warpdem.analysis.pass_metrics`, which it replaces)), runs it in the loop of
:mod:`warpdem.runner` and writes into one output folder (:mod:`warpdem.io.run_folder`)::

    run.json            the run record: scene configuration, options, status, summary, the
                        seconds of each phase (``timings_s``, :data:`~warpdem.io.run_folder.TIMINGS`);
                        what ``warpdem resume DIR`` reads
    results.h5          HDF5 results (layout in :mod:`warpdem.io.hdf5`)
    trajectory.usd      USD trajectory (layout in :mod:`warpdem.io.usd`)
    vtk/series.pvd      with ``vtk``: the VTK series for ParaView, one .vtu per frame
                        (:mod:`warpdem.io.vtk`, written from results.h5 at the end)
    forces.csv          tool forces, mean over blocks of ``force_average`` steps
    metrics.json        analysis.pass_metrics of the state before and after the pass
    tool_forces.png     draught / vertical / lateral force over time
    furrow_profile.png  surface across the furrow before and after the pass
    checkpoints/        the newest two checkpoints (step_<pass step>.npz)
    .lock               while a run or a resume writes into the folder (RunLock): one at a time

Tool forces are recorded every step (``/tools/step_force`` in the HDF5 file); ``forces.csv``,
the plot and the force metrics use their means over blocks of ``force_average`` steps (default
the experiment's ``record_interval_s``, else 1 ms), because the force fluctuates strongly from
step to step.

Frames (USD and HDF5 particle data) are taken every ``frame_stride`` steps, frame 0 being the
state at the start of the pass. Frame data are copied off the device into a ring of host
buffers while the solver goes on, and written from there by one writer thread
(:class:`~warpdem.runner.FrameWriter`; at most a few frames in flight).

Checkpoints are written every ``checkpoint_interval_s`` seconds of wall-clock time (or every
``checkpoint_every`` steps, where given), at the last step, and when the run is
interrupted (SIGINT/Ctrl-C, SIGTERM) or an observer fails: the files are flushed first, the
checkpoint is written atomically, the files are closed and :class:`RunInterrupted` says how to
resume. Once every step is done the record says "simulated" until the last files (means,
forces.csv, metrics) are written: a run that fails or is killed then resumes from its last
step straight to them. Signals wait for the end of an advance call, or of the last files.
:func:`resume` rebuilds the experiment from the scene configuration in ``run.json`` through
:data:`EXPERIMENT_BUILDERS` (a run folder is data: no name read from it is imported), restores
the newest checkpoint (the complete State: contact list, contact histories, the rebuild flag,
and the solver's scalars and counters), cuts whatever the files hold beyond it and goes on; on
the CPU the result is bit-identical to an uninterrupted run.

A failed write (a full disk) stops the run at once with :class:`RunWriteFailed`, naming the
file; nothing is written after it, so the newest checkpoint points into intact data, and a
resume that cannot continue a results file sets it aside and begins a new one at the
checkpoint. docs/outputs.md ("What a run folder guarantees") says what survives each failure.
"""
from __future__ import annotations

import contextlib
import math
import os
import signal
import time as _time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import warp as wp

from . import plots
from .analysis import check_analysis_parameters, furrow_profile, pass_metrics, profile_parameters
from .device_arrays import host_copy
from .errors import ConfigError, check_positive
from .io.checkpoint import (
    CheckpointError,
    latest_checkpoint,
    list_checkpoints,
    remove_temporaries,
    restore_checkpoint,
)
from .io.csv import write_forces_csv
from .io.hdf5 import FRAME_COMPRESSION, block_means, check_frame_compression, read_pass, require_h5py
from .io.run_folder import (
    FILES,
    RUN_FORMAT,
    TIMINGS,
    RunLock,
    check_run_name,
    json_ready,
    prepare_out_dir,
    read_run_json,
    write_json,
)
from .io.usd import COLOR_MODES, require_pxr
from .io.vtk import VTK_DIR, require_meshio, write_vtk_series
from .model import ParticleRows
from .provenance import run_sources
from .runner import (
    BackgroundWriter,
    Checkpointer,
    FrameWriter,
    LoopRun,
    Observer,
    Progress,
    RunFiles,
    SignalGuard,
    StepForceWriter,
    bond_counts,
    run_loop,
    signal_number,
    steps_for,
    steps_per_interval,
)
from .runner.writer import WriteError
from .scenes.calibration import BUILDER_NAME as CALIBRATION_BUILDER
from .scenes.calibration import load_calibration_dict
from .scenes.experiment import load_scene_dict

MAX_CHUNK = 256
"""Steps per Solver.advance call at most: signals are answered between calls."""

EXPERIMENT_BUILDERS: dict[str, Callable[[dict], Any]] = {"scene": load_scene_dict,
                                                          CALIBRATION_BUILDER: load_calibration_dict}
"""What rebuilds an experiment from its ``config`` for :func:`resume`: ``run.json``'s
``builder`` names one of these. Experiments of the Python API add theirs with
:func:`register_builder`."""


def register_builder(name: str, build: Callable[[dict], Any]) -> None:
    """Let :func:`resume` rebuild experiments whose ``builder_name`` is ``name`` with
    ``build(config)``. Registering a name again with another function is a ValueError (a
    resumed run must be rebuilt by what built it)."""
    name = str(name)
    known = EXPERIMENT_BUILDERS.get(name)
    if known is not None and known != build:
        raise ValueError(f"experiment builder {name!r} is already registered (as {known!r})")
    EXPERIMENT_BUILDERS[name] = build


def _check_builder(name: str | None) -> None:
    """A builder a run record will name must be registered, or resume could not rebuild the run."""
    if name is not None and name not in EXPERIMENT_BUILDERS:
        raise ConfigError(f"builder = {name!r}: not a registered experiment builder; known are "
                          f"{sorted(EXPERIMENT_BUILDERS)} (register_builder adds one)")


def _experiment_from_record(rec: dict, path: Path) -> Any:
    """The experiment of a run record, rebuilt by the registered builder it names."""
    name = rec.get("builder")
    if name is None and "factory" in rec:
        raise ConfigError(f"{path}: names its experiment by factory = {rec['factory']!r}, not by a builder: a "
                          f"record of an older warpdem, whose checkpoints this one does not read; start the run "
                          f"again, or pass the experiment to resume()")
    if not isinstance(name, str) or name not in EXPERIMENT_BUILDERS:
        raise ConfigError(f"{path}: builder = {name!r}: not a known experiment builder; known are "
                          f"{sorted(EXPERIMENT_BUILDERS)} (register_builder adds one), or pass the experiment to "
                          f"resume()")
    return EXPERIMENT_BUILDERS[name](rec["config"])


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


class RunWriteFailed(OSError):
    """A file of the run could not be written (a full disk, a quota, an I/O error): the run
    stopped, its files are closed, and, when ``resumable``, ``warpdem resume`` goes on from the
    newest checkpoint (``checkpoint_step``) once there is room. ``filename`` is the path that
    failed, ``exit_code`` :data:`EXIT_WRITE`. ``hdf5_damaged``: the HDF5 library failed to write
    the results file; it can then crash as it releases that file's last handles (when they are
    garbage-collected, or as the process ends), so the process should end at once
    (``os._exit``, as the command line does); the results file is rebuilt by the resume."""

    def __init__(self, message: str, out_dir: Path, path: str | None, step: int, checkpoint_step: int | None,
                 errno_: int | None = None, hdf5_damaged: bool = False) -> None:
        super().__init__(message)
        self.errno, self.filename = errno_, path
        self.out_dir, self.step, self.checkpoint_step = out_dir, step, checkpoint_step
        self.resumable = checkpoint_step is not None
        self.hdf5_damaged = hdf5_damaged
        self.exit_code = EXIT_WRITE

    def __str__(self) -> str:
        return str(self.args[0])


EXIT_WRITE = 4
"""The exit status of a run stopped by a failed write (:class:`RunWriteFailed`)."""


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
    timings_s: dict[str, float | None] = field(default_factory=dict)

    def summary(self) -> str:
        """A few lines for the terminal: status, steps, simulated and wall time (s), speed, the mean
        tool forces (N) and the output files."""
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


def check_device(device: str) -> str:
    """``device`` if Warp has it, else :class:`ConfigError` listing the devices there are."""
    wp.init()
    try:
        return str(wp.get_device(device))
    except Exception:
        have = ", ".join(d.alias for d in wp.get_devices())
        raise ConfigError(f"device = {device!r}: not available (devices here: {have})") from None


def _record_interval(experiment: Any) -> float:
    """The experiment's ``record_interval_s`` (s) when it has one, else 1 ms."""
    v = getattr(experiment, "record_interval_s", None)
    return float(v) if isinstance(v, (int, float)) and v > 0 else 1e-3


def _preparation_timings(described: dict, prepare_s: float) -> dict[str, float | None]:
    """The ``prepare``, ``insertion`` and ``settling`` seconds of :data:`TIMINGS` of an
    ``experiment.prepare`` that took ``prepare_s`` (s), the split read off the bed record of the
    experiment's ``describe()`` (``bed.settle``: ``insert_wall_s`` of each round, ``wall_time_s``
    of the whole fill, ``loaded_from_cache``, as a soil bin records them); null where it has none."""
    out: dict[str, float | None] = {"prepare": prepare_s, "insertion": None, "settling": None}
    info = (described.get("bed") or {}).get("settle") if isinstance(described, dict) else None
    if not isinstance(info, dict):
        return out
    if info.get("loaded_from_cache"):
        return {**out, "insertion": 0.0, "settling": 0.0}
    try:
        insertion = sum(float(r["insert_wall_s"]) for d in info["deposits"] for r in d["rounds"])
        fill = float(info["wall_time_s"])
    except (KeyError, TypeError, ValueError):
        return out
    return {**out, "insertion": insertion, "settling": max(0.0, fill - insertion)}


def _checkpoint_rule(options: dict) -> str:
    """When the run's checkpoints are written, in words (for the log)."""
    if options.get("checkpoints") is False:
        return "never (a world of a packed model)"
    if options["checkpoint_interval_s"] is not None:
        return f"every {options['checkpoint_interval_s']:g} s of wall-clock time and at the end"
    return f"every {options['checkpoint_every']} steps" if options["checkpoint_every"] else "at the end only"


def _add_timings(record: dict, phases: dict[str, float | None]) -> None:
    """Add ``phases`` (s; None: not measured) to the record's ``timings_s`` (:data:`TIMINGS`),
    which sums them over a run and its resumes."""
    t = record.setdefault("timings_s", {k: None for k in TIMINGS})
    for k, v in phases.items():
        if v is not None:
            t[k] = (t.get(k) or 0.0) + float(v)


def _one_line(exc: BaseException) -> str:
    """The message of ``exc`` on one line (pxr's begin with a line break), its type where it has none."""
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def _set_aside(path: Path) -> Path | None:
    """Rename ``path`` (when it exists) to ``<name>.damaged`` beside it; returns the new path."""
    if not path.exists():
        return None
    kept = path.with_name(path.name + ".damaged")
    os.replace(path, kept)
    return kept


def _newest_checkpoint_step(folder: Path) -> int | None:
    """The step of the newest checkpoint file in ``folder`` (from its name: nothing is read)."""
    found = list_checkpoints(folder)
    return int(found[-1].stem.split("_", 1)[1]) if found else None


# -- the run --------------------------------------------------------------------------------
class _Run:
    """One run (new or resumed): the record, the files and the observers of the loop."""

    def __init__(self, experiment: Any, model: Any, state: Any, solver: Any, out: Path, record: dict,
                 progress: bool, log: Callable[[str], None], background: bool, signals: SignalGuard,
                 observers: Sequence[Observer] = ()) -> None:
        self.exp, self.model, self.state, self.solver = experiment, model, state, solver
        self.out, self.rec, self.log, self.signals = out, record, log, signals
        self.extra_observers = list(observers)
        o = record["options"]
        self.dt = float(record["dt_s"])
        self.total_steps = int(record["total_steps"])
        self.frame_stride = int(o["frame_stride"])
        self.checkpoint_every = int(o["checkpoint_every"])
        self.checkpoint_interval_s = o["checkpoint_interval_s"]
        self.force_average = int(o["force_average"])
        self.keep = int(o["keep_checkpoints"])
        self.mesh_names = list(model.mesh_names) if model.mesh_count else []
        self.m = len(self.mesh_names)
        self.files = RunFiles(BackgroundWriter(background))
        self.want_progress = progress
        self.pass_step = 0
        self.bonds = bond_counts(state)
        self.steps_out = StepForceWriter(self.files, model)
        self.frames: FrameWriter | None = None

    # -- files -------------------------------------------------------------------------------
    def _path(self, key: str) -> Path:
        return self.out / FILES[key]

    def _frame_writer(self, frames: int) -> FrameWriter:
        return FrameWriter(self.files, self.model, self.solver, self.frame_stride, frames, bool(self.bonds),
                           contact_forces=bool(self.rec["options"].get("vtk")))  # the VTK series shows them

    def open_new(self) -> None:
        usd = self._path("usd") if self.rec["options"]["usd"] else None
        self.files.create(self._path("hdf5"), usd, self.model, self.rec, self.bonds[1] if self.bonds else None)
        self.frames = self._frame_writer(0)
        self.frames.write(self.state, self.pass_step)  # frame 0: the state at the start of the pass

    def open_resume(self, ckpt: Any) -> None:
        """Continue the files from the checkpoint ``ckpt``; a results file that cannot be
        continued (damaged by a full disk, say) is set aside and begun again at the checkpoint
        (:meth:`_begin_again`); a trajectory that cannot is set aside and the run goes on without."""
        o = self.rec["options"]
        self.pass_step = int(ckpt.extra["pass_step"])
        frames = int(ckpt.extra["frames"])
        try:
            self.files.reopen_results(self._path("hdf5"), self.pass_step, frames)
        except Exception as exc:  # noqa: BLE001 - h5py raises OSError, KeyError, ValueError for a damaged file
            self._begin_again(ckpt, _one_line(exc))
            return
        if o["usd"]:
            try:
                self.files.reopen_trajectory(self._path("usd"), self.model, o["usd_color"], frames)
            except Exception as exc:  # noqa: BLE001 - pxr raises Tf.ErrorException
                kept = _set_aside(self._path("usd"))
                o["usd"] = False
                self.log(f"warpdem: warning: {self._path('usd')}: cannot continue the trajectory ({_one_line(exc)})"
                         + (f"; moved to {kept.name}" if kept else "") + ": the run goes on without one")
        self.frames = self._frame_writer(frames)

    def _begin_again(self, ckpt: Any, why: str) -> None:
        """New results (and trajectory) files beginning at the checkpoint ``ckpt``, the old ones
        set aside as ``<name>.damaged``: what they held before the checkpoint is lost from the
        results, and the record says from which step they run (``results_from_step``)."""
        moved = [p.name for p in (_set_aside(self._path("hdf5")),
                                  _set_aside(self._path("usd")) if self.rec["options"]["usd"] else None) if p]
        usd = self._path("usd") if self.rec["options"]["usd"] else None
        at_checkpoint = {**self.rec, "start_time_s": float(ckpt.extra["time_s"])}
        self.files.create(self._path("hdf5"), usd, self.model, at_checkpoint, self.bonds[1] if self.bonds else None)
        self.frames = self._frame_writer(0)
        self.frames.write(self.state, self.pass_step)
        self.rec["results_from_step"] = self.pass_step
        self.log(f"warpdem: warning: {self._path('hdf5')}: cannot continue the results file ({why})"
                 + (f"; set aside as {', '.join(moved)}" if moved else "")
                 + f". New files begin at the checkpoint's step {self.pass_step}: the frames and step forces "
                   f"before it are lost, and forces.csv and the metrics cover steps {self.pass_step} to "
                   f"{self.total_steps} only")

    def _close_files(self, status: str) -> None:
        self.files.close(status, self.pass_step)

    def _update_record(self, **kw: Any) -> None:
        self.rec.update(kw)
        self.rec["updated"] = _time.strftime("%Y-%m-%dT%H:%M:%S")
        write_json(self._path("run_json"), self.rec)

    def _failed(self) -> None:
        """Close the files and record the run as failed (the error on its way is the one to report)."""
        try:
            self._close_files("failed")
        finally:
            self._update_record(status="failed", steps_completed=self.pass_step)

    def _write_failed(self, exc: OSError, status: str, where: str) -> RunWriteFailed:
        """Close what can be closed after the write error ``exc`` and record ``status`` where the
        disk still takes it (each further error of it is expected, and not the one to report);
        the :class:`RunWriteFailed` to raise."""
        try:
            self._close_files(status)
        except Exception:  # noqa: BLE001 - the full disk again: the first error is the one to report
            pass
        ckpt_step = _newest_checkpoint_step(self._path("checkpoints"))
        path = exc.filename if isinstance(exc.filename, str) else getattr(exc, "written_path", None)
        error = exc.strerror or str(exc)
        try:
            self._update_record(status=status, steps_completed=self.pass_step, last_checkpoint_step=ckpt_step,
                                error=f"{path}: {error}" if path else error)
        except OSError:
            pass
        msg = (f"writing {path or 'the run files'} failed: {error} ({where}, step {self.pass_step}/"
               f"{self.total_steps}); the files in {self.out} are closed. ")
        if ckpt_step is None:
            msg += "No checkpoint was written: make room and start the run again (--overwrite)."
        else:
            msg += (f"The newest checkpoint is at step {ckpt_step}: make room and resume with: "
                    f"warpdem resume {self.out}")
        return RunWriteFailed(msg, self.out, path, self.pass_step, ckpt_step, exc.errno,
                              bool(getattr(exc, "hdf5", False)))

    # -- loop ----------------------------------------------------------------------------------
    def loop(self, resumed_from: int | None) -> RunResult:
        """Run the loop to the last step, then write the last files; signals wait for the end of
        an advance call or of the last files."""
        with self.signals.defer():
            result = self.finish(self._simulate(resumed_from), resumed_from)
        if self.signals.pending is not None:
            self.log(f"warpdem: {signal.Signals(self.signals.pending).name} came while the last files were "
                     f"written: the run is complete")
        return result

    def finish(self, wall: float, resumed_from: int | None) -> RunResult:
        """The last files of a run whose every step is done (status "simulated"), with signals
        deferred; a signal or an error on the way records the run as interrupted or failed."""
        try:
            result = self._finish(wall, resumed_from)
        except KeyboardInterrupt as exc:  # a second signal: the first waits for the last files
            signum = signal_number(exc)
            try:
                self._close_files("interrupted")
            finally:
                self._update_record(status="interrupted", steps_completed=self.pass_step)
            if self.rec["options"].get("checkpoints") is False:  # a world of a packed model
                raise RunInterrupted(f"interrupted by {signal.Signals(signum).name} while the last files were "
                                     f"written; the run keeps no checkpoints: start it again", self.out, signum,
                                     self.pass_step, False) from None
            raise RunInterrupted(f"interrupted by {signal.Signals(signum).name} while the last files were "
                                 f"written; every step is done and checkpointed: write them with: "
                                 f"warpdem resume {self.out}", self.out, signum, self.pass_step, True) from None
        except Exception as exc:
            err = WriteError.of(exc, self._path("hdf5")) if not isinstance(exc, OSError) else exc
            if isinstance(exc, RunWriteFailed) or not isinstance(err, OSError):
                self._failed()
                raise
            raise self._write_failed(err, "failed", "writing the last files") from exc
        except BaseException:
            self._failed()
            raise
        return result

    def _simulate(self, resumed_from: int | None) -> float:
        """The loop to the last step; returns the run's wall time so far (s), recorded with the
        status "simulated"."""
        st = self.state
        t_start = float(self.rec["start_time_s"])
        bar = Progress(self.want_progress, self.total_steps * self.dt, st.time - t_start, t_start, self.log)
        checkpoints = Checkpointer(
            self.files, self._path("checkpoints"), self.checkpoint_every, self.total_steps, self.keep,
            step_forces=self.steps_out, frames=self.frames, log=self.log,
            last=self.pass_step if resumed_from is not None else None, interval_s=self.checkpoint_interval_s)
        observers = [self.steps_out, self.frames, checkpoints, *self.extra_observers, bar]
        run = LoopRun(model=self.model, state=st, solver=self.solver, dt=self.dt, step=self.pass_step,
                      steps=self.total_steps)
        frames0 = self.frames.write_time_s  # frame 0 of a new run: written before the loop
        wall0 = _time.perf_counter()
        status = "failed"
        loop_s, drain_s = 0.0, 0.0
        try:
            try:
                run_loop(self.solver, st, self.dt, observers, max_chunk=MAX_CHUNK, signals=self.signals, run=run)
            finally:
                self.pass_step = run.step
                loop_s = _time.perf_counter() - wall0
            self.files.writer.drain()
            drain_s = _time.perf_counter() - wall0 - loop_s
            status = "simulated"
        except KeyboardInterrupt as exc:
            signum = signal_number(exc)
            try:
                self.files.writer.drain()
            except BaseException as err:  # noqa: BLE001 - report; the files still get closed
                self.log(f"warpdem: could not finish writing at the interrupt ({err!r})")
            status = "interrupted"
            self._close_files(status)
            ckpt_step = _newest_checkpoint_step(self._path("checkpoints"))
            wall = float(self.rec.get("wall_time_s", 0.0)) + _time.perf_counter() - wall0
            _add_timings(self.rec, self._loop_timings(loop_s, frames0, checkpoints, _time.perf_counter() - wall0
                                                      - loop_s))
            self._update_record(status=status, steps_completed=self.pass_step, wall_time_s=wall,
                                last_checkpoint_step=ckpt_step)
            name = signal.Signals(signum).name
            msg = (f"interrupted by {name} at step {self.pass_step}/{self.total_steps} "
                   f"(t = {st.time:.6g} s); the files in {self.out} are closed. ")
            if ckpt_step is None:
                msg += "No checkpoint was written: start the run again."
            else:
                msg += (f"The newest checkpoint is at step {ckpt_step}. "
                        f"Resume with: warpdem resume {self.out}")
            raise RunInterrupted(msg, self.out, signum, self.pass_step, ckpt_step is not None) from None
        except OSError as exc:  # a write of the files (WriteError: as HDF5 reports it)
            status = "write failed"
            raise self._write_failed(exc, "failed", "in the pass") from exc
        finally:
            if status == "failed":
                self._failed()
        wall = float(self.rec.get("wall_time_s", 0.0)) + _time.perf_counter() - wall0
        _add_timings(self.rec, self._loop_timings(loop_s, frames0, checkpoints, drain_s))
        self._update_record(status="simulated", steps_completed=self.pass_step, wall_time_s=wall)
        return wall

    def _loop_timings(self, loop_s: float, frames0: float, checkpoints: Checkpointer,
                      drain_s: float) -> dict[str, float]:
        """The loop's phases of :data:`TIMINGS` (s): the solver's time is the loop's ``loop_s``
        less what the frame writer (beyond its ``frames0`` before the loop) and the
        checkpointer spent in it; ``drain_s`` the wait for the writer after it."""
        in_loop = self.frames.write_time_s - frames0
        return {"pass": max(0.0, loop_s - in_loop - checkpoints.write_time_s),
                "frames": self.frames.write_time_s, "checkpoints": checkpoints.write_time_s,
                "writer_drain": drain_s}

    # -- end of the run -------------------------------------------------------------------------
    def _finish(self, wall_total: float, resumed_from: int | None) -> RunResult:
        t_analysis = _time.perf_counter()
        st, model = self.state, self.model
        files = {k: self._path(k) for k in ("run_json", "hdf5")}
        if self.files.usd is not None:
            files["usd"] = self._path("usd")
        after = host_copy(st.particle_q)
        radii = host_copy(model.particle_radius)
        tags = model.particle_tag
        bonds = bond_counts(st) if self.bonds else None
        self.files.h5.write_final(self.pass_step, st.time, {
            "position": after, "velocity": host_copy(st.particle_qd), "angular_velocity": host_copy(st.particle_omega)},
            **({"bonds_broken": bonds[0], "bonds_total": bonds[1]} if bonds else {}))
        before = self.files.h5.frame0_position()
        t, f, q = block_means(*self.files.h5.step_series(), self.force_average, self.dt)
        self.files.h5.write_means(t, f, q, self.force_average)
        files["forces_csv"] = write_forces_csv(self._path("forces_csv"), self.mesh_names, t, f, q)

        params = self._params()
        measure = getattr(self.exp, "pass_metrics", pass_metrics)  # an experiment may measure its own metrics
        metrics, error = measure(params, before, after, radii, tags, t, f, self.mesh_names,
                                 self.rec["primary_tool"], bonds, self.log, volumes=model.particle_volume)
        self.files.h5.write_metrics(metrics)
        write_json(self._path("metrics_json"), metrics)
        files["metrics_json"] = self._path("metrics_json")
        self._close_files("complete")
        if self.rec["options"].get("vtk"):
            files.update(self._vtk())

        summary = {"metrics_error": error, "steps_per_s": self.pass_step / wall_total if wall_total else None}
        _add_timings(self.rec, {"analysis": _time.perf_counter() - t_analysis})
        self._update_record(status="complete", steps_completed=self.pass_step, wall_time_s=wall_total,
                            summary={**summary, "files": {k: str(p) for k, p in files.items()}})
        if self.rec["options"].get("plots", True):
            t_plots = _time.perf_counter()
            files.update(self._plots(params, before, after, radii, t, f))
            _add_timings(self.rec, {"plots": _time.perf_counter() - t_plots})
            self._update_record(summary={**summary, "files": {k: str(p) for k, p in files.items()}})
        return RunResult(
            out_dir=self.out, name=self.rec["name"], status="complete", steps=self.pass_step,
            sim_time=self.pass_step * self.dt, wall_time=wall_total, particle_count=model.particle_count,
            device=str(model.device), files=files, metrics=metrics, metrics_error=error,
            resumed_from_step=resumed_from, timings_s=dict(self.rec["timings_s"]),
        )

    def _vtk(self) -> dict[str, Path]:
        """The VTK series, from the closed results file; a failure is a warning (the run's
        results are written)."""
        try:
            return {"vtk": write_vtk_series(self._path("hdf5"), self.out / VTK_DIR)}
        except Exception as exc:  # noqa: BLE001 - the series is a view of results.h5, which is complete
            self.log(f"warpdem: warning: the VTK series failed ({type(exc).__name__}: {exc}); write it with: "
                     f"warpdem export {self.out} --to vtk")
            return {}

    def _params(self) -> dict:
        try:
            return dict(self.exp.analysis_parameters())
        except Exception as exc:  # noqa: BLE001 - checked before the run (_check_analysis); reported with the metrics
            self.log(f"warpdem: analysis parameters unavailable ({exc})")
            return {}

    def _plots(self, params: dict, before, after, radii, t, f) -> dict[str, Path]:
        """The plots; they are optional: a failure is a warning (the run's results are written)."""
        out: dict[str, Path] = {}
        try:
            if self.m and len(t):
                out["plot_forces"] = plots.plot_tool_forces(self._path("plot_forces"), t, f, self.mesh_names,
                                                            self.force_average * self.dt)
            kw = profile_parameters(params)
            if kw is not None:
                prof = furrow_profile(before, radii, after, radii, **kw)
                out["plot_profile"] = plots.plot_furrow_profile(self._path("plot_profile"), prof)
        except ConfigError as exc:
            self.log(f"warpdem: warning: plots skipped ({exc})")
        except Exception as exc:  # noqa: BLE001 - a plot is optional: the results are written
            self.log(f"warpdem: warning: a plot failed ({type(exc).__name__}: {exc})")
        return out


def metrics_from_results(out_dir: str | os.PathLike, before_frame: int = 0, after_frame: int = -1) -> dict:
    """Recompute the metrics of a finished (or interrupted) run from its folder: the particles of
    two saved frames of ``results.h5`` (default the first and the last), the saved tool forces,
    and the analysis parameters of the recorded experiment. With the defaults on a complete run
    this gives back ``metrics.json``; other frames give the metrics part-way through the pass
    (for notebooks)."""
    out = Path(out_dir)
    experiment = _experiment_from_record(read_run_json(out), out / FILES["run_json"])
    r = read_pass(out / FILES["hdf5"], before_frame, after_frame)
    measure = getattr(experiment, "pass_metrics", pass_metrics)
    metrics, _ = measure(experiment.analysis_parameters(), r.before, r.after, r.radii, r.tags, r.time, r.force,
                         r.tool_names, r.primary, r.bonds, volumes=r.volumes)
    return metrics


# -- public entry points ------------------------------------------------------------------------
def _say(log: Callable[[str], None] | None) -> Callable[[str], None]:
    return log if log is not None else (lambda msg: print(msg, flush=True))


def _check_writers(with_usd: bool, with_vtk: bool = False) -> None:
    require_h5py()
    if with_usd:
        require_pxr()
    if with_vtk:
        require_meshio()


def check_plots(plots: Any) -> None:
    """:class:`ConfigError` unless ``plots`` (a run draws its plots) is True or False."""
    if not isinstance(plots, bool):
        raise ConfigError(f"plots = {plots!r}: must be True or False")


def _check_analysis(experiment: Any) -> None:
    """The experiment's analysis parameters must be computable and keywords compute_all takes:
    an error before the run, not a metric missing after it."""
    try:
        params = experiment.analysis_parameters()
    except ConfigError as exc:
        raise ConfigError(f"{experiment.name}: analysis parameters: {exc}") from None
    except Exception as exc:  # noqa: BLE001 - any failure here is the experiment's to fix, before the run
        raise ConfigError(f"{experiment.name}: analysis_parameters() failed ({type(exc).__name__}: {exc})") from None
    try:
        check_analysis_parameters(params)
    except ConfigError as exc:
        raise ConfigError(f"{experiment.name}: {exc}") from None


def _whole(key: str, v: Any, low: int) -> None:
    if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or int(v) != v or v < low):
        raise ConfigError(f"{key} = {v!r}: must be a whole number >= {low}")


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
    checkpoint_interval_s: float = 60.0,
    force_average: int | None = None,
    usd: bool = True,
    usd_color: str = "tag",
    frame_compression: str = FRAME_COMPRESSION.default,
    vtk: bool | None = None,
    plots: bool = True,
    progress: bool = True,
    overwrite: bool = False,
    cache_dir: str | os.PathLike | None = None,
    builder: str | None = None,
    keep_checkpoints: int = 2,
    background_writes: bool = True,
    observers: Sequence[Observer] = (),
    log: Callable[[str], None] | None = None,
) -> RunResult:
    """Run ``experiment`` on ``device`` and write every output into ``out_dir``.

    Args:
        experiment: the experiment to run, with the ``Experiment`` interface of
            :mod:`warpdem.scenes` (see the module docstring).
        out_dir: the output folder; created if missing.
        device: the Warp device to run on, e.g. "cpu" or "cuda:0".
        frame_stride: steps between frames (USD and HDF5 particle data); default 10 ms of
            simulated time.
        checkpoint_every: steps between checkpoints; 0 = only at the last step and when
            interrupted; default: every ``checkpoint_interval_s`` of wall-clock time instead.
        checkpoint_interval_s: wall-clock seconds between checkpoints when ``checkpoint_every``
            is not given (> 0; default 60 s: a killed run loses at most about that much work,
            and a paper-size pass that takes seconds on a GPU writes one, at its end, instead
            of stalling on ten).
        force_average: steps per force sample in forces.csv and the force metrics; default the
            experiment's ``record_interval_s`` (a scene's ``run.record_interval_s``), else 1 ms.
        usd: write the USD trajectory (needs usd-core).
        usd_color: what colours the USD particles, one of :data:`~warpdem.io.usd.COLOR_MODES`
            ("tag" or "speed").
        vtk: write the VTK series for ParaView (``vtk/series.pvd``, needs meshio) from the
            results file at the end; None: the scene's ``[output] vtk`` (the experiment's
            ``config["output"]["vtk"]``), else no.
        plots: draw ``tool_forces.png`` and ``furrow_profile.png`` at the end (many runs made
            only for their metrics, as the loop's, leave them out: about a tenth of a small run).
        frame_compression: the HDF5 filter of the frames' particle arrays, one of
            :data:`~warpdem.io.hdf5.FRAME_COMPRESSION`'s choices ("none", "lzf", "gzip"; with
            hdf5plugin installed "blosc2-lz4", "zstd"); kept in the run record for a resume.
        progress: show a tqdm bar over the simulated time (nothing without tqdm).
        overwrite: replace an earlier run in ``out_dir`` (otherwise that is an error).
        cache_dir: handed to ``experiment.prepare``.
        builder: the name in :data:`EXPERIMENT_BUILDERS` that rebuilds the experiment from
            its ``config`` for :func:`resume`; default ``experiment.builder_name`` (none: resume
            then needs the experiment passed).
        keep_checkpoints: how many of the newest checkpoints to keep in ``checkpoints/``
            (a whole number >= 1).
        background_writes: write frames and checkpoints on a writer thread while the solver
            goes on (otherwise each is written at once).
        observers: more :class:`~warpdem.runner.Observer` s for the loop (they only read).
        log: takes each progress message; default print.

    Returns:
        The :class:`RunResult` of the finished run.

    Raises:
        ConfigError: bad options, builder, analysis parameters, device or output directory
            (before anything runs).
        RunInterrupted: SIGINT/SIGTERM; the files are closed and the message says how to resume.
        SimulationError: the solver stopped; files are closed with status "failed". An
            observer that raises leaves a checkpoint of the state after the advance call it
            observed (then status "failed").
    """
    say = _say(log)
    check_run_name(experiment.name)
    dt, duration = float(experiment.dt), float(experiment.duration)
    if not (dt > 0 and math.isfinite(dt)):
        raise ConfigError(f"dt = {experiment.dt!r} s: must be > 0")
    if not (duration > 0 and math.isfinite(duration)):
        raise ConfigError(f"duration = {experiment.duration!r} s: must be > 0")
    if usd_color not in COLOR_MODES:
        raise ConfigError(f"usd_color = {usd_color!r}: must be one of {COLOR_MODES}")
    _whole("frame_stride", frame_stride, 1)
    _whole("force_average", force_average, 1)
    _whole("checkpoint_every", checkpoint_every, 0)
    _whole("keep_checkpoints", keep_checkpoints, 1)
    check_positive("checkpoint_interval_s", checkpoint_interval_s)
    builder = builder or getattr(experiment, "builder_name", None)
    _check_builder(builder)
    dev = check_device(device)
    if vtk is None:
        vtk = bool(((getattr(experiment, "config", None) or {}).get("output") or {}).get("vtk", False))
    _check_writers(usd, vtk)
    check_plots(plots)
    check_frame_compression(frame_compression)
    _check_analysis(experiment)
    out, lock = prepare_out_dir(out_dir, overwrite, say)
    with lock:
        remove_temporaries(out / FILES["checkpoints"])
        return _run_new(experiment, out, say, device, dev, duration, builder, frame_stride, checkpoint_every,
                        checkpoint_interval_s, force_average, usd, usd_color, frame_compression, progress,
                        cache_dir, keep_checkpoints, background_writes, observers, bool(vtk), plots)


def _new_record(experiment: Any, builder: str | None, device: str, duration: float) -> dict:
    """The record of a run before its model is prepared (status "preparing")."""
    return {
        "format": RUN_FORMAT,
        "name": str(experiment.name),
        "status": "preparing",
        "builder": builder,
        "config": experiment.config,
        "options": {"device": device},
        "duration_s": duration,
        "total_steps": steps_for(duration, float(experiment.dt)),
        "created": _time.strftime("%Y-%m-%dT%H:%M:%S"),
        "sources": run_sources(),
    }


def _prepared_record(record: dict, experiment: Any, model: Any, state: Any, solver: Any, prepare_s: float,
                     say: Callable[[str], None], *, device: str, frame_stride: int | None,
                     checkpoint_every: int | None, checkpoint_interval_s: float | None, force_average: int | None,
                     usd: bool, usd_color: str, frame_compression: str, vtk: bool, keep_checkpoints: int,
                     cache_dir: str | os.PathLike | None, plots: bool = True) -> None:
    """Complete ``record`` once ``experiment`` is prepared: the options as the run applies
    them, its time step and steps, the model, solver and experiment described. Raises
    :class:`ConfigError` for a primary tool that is not a mesh of the model or a
    ``force_average`` longer than the run. Neither ``checkpoint_every`` nor
    ``checkpoint_interval_s``: a run without checkpoints (option ``checkpoints`` False)."""
    dt, duration = float(experiment.dt), float(record["duration_s"])  # prepare may shorten the step
    tool_names = list(getattr(experiment, "tool_names", []) or [])
    meshes = list(model.mesh_names) if model.mesh_count else []
    primary = tool_names[0] if tool_names else (meshes[0] if meshes else None)
    if meshes and primary not in meshes:
        raise ConfigError(f"{experiment.name}: tool_names[0] = {primary!r} (the tool the metrics use): not a "
                          f"tool mesh of the model ({meshes})")
    total = steps_for(duration, dt)
    options = {
        "device": device,
        "frame_stride": int(frame_stride or steps_per_interval(0.01, dt)),
        "checkpoint_every": int(checkpoint_every or 0),
        "checkpoint_interval_s": (float(checkpoint_interval_s) if checkpoint_every is None and checkpoint_interval_s
                                  is not None else None),
        **({"checkpoints": False} if checkpoint_every is None and checkpoint_interval_s is None else {}),
        "force_average": int(force_average or steps_per_interval(_record_interval(experiment), dt)),
        "usd": bool(usd),
        "usd_color": usd_color,
        "frame_compression": frame_compression,
        **({"vtk": True} if vtk else {}),  # absent: no VTK (the records of runs without it as before)
        **({} if plots else {"plots": False}),  # absent: the plots
        "keep_checkpoints": int(keep_checkpoints),
        "cache_dir": None if cache_dir is None else str(cache_dir),
    }
    if options["force_average"] > total:
        if force_average is not None:
            raise ConfigError(f"force_average = {force_average} steps: longer than the run ({total} steps of "
                              f"{dt:.4g} s): forces.csv and the force metrics would have no sample; give at "
                              f"most {total} (--force-average)")
        say(f"warpdem: warning: the record interval ({options['force_average']} steps) is longer than the "
            f"run ({total} steps): one force sample of the whole run")
        options["force_average"] = total
    record.update(options=options, dt_s=dt, total_steps=total, primary_tool=primary,
                  model=model.describe(), solver=solver.describe(), experiment=experiment.describe(),
                  device=str(model.device),
                  start_time_s=float(state.time), start_step_count=int(state.step_count),
                  particle_count=int(model.particle_count))
    _add_timings(record, _preparation_timings(record["experiment"], prepare_s))
    say(f"{experiment.name}: {model.particle_count} particles, {total} steps of {dt:.4g} s "
        f"({duration:.4g} s), a frame every {options['frame_stride']} steps, "
        f"a checkpoint {_checkpoint_rule(options)}")


def _run_new(experiment: Any, out: Path, say: Callable[[str], None], device: str, dev: str, duration: float,
             builder: str | None, frame_stride: int | None, checkpoint_every: int | None,
             checkpoint_interval_s: float, force_average: int | None, usd: bool, usd_color: str,
             frame_compression: str, progress: bool, cache_dir: str | os.PathLike | None, keep_checkpoints: int,
             background_writes: bool, observers: Sequence[Observer], vtk: bool = False,
             plots: bool = True) -> RunResult:
    """:func:`run_experiment` once its folder is locked."""
    record = _new_record(experiment, builder, device, duration)
    write_json(out / FILES["run_json"], record)
    with SignalGuard() as signals:
        try:
            say(f"{experiment.name}: preparing on {dev} ...")
            t_prepare = _time.perf_counter()
            model, state, solver = experiment.prepare(device=device, cache_dir=cache_dir, log=say)
            _prepared_record(record, experiment, model, state, solver, _time.perf_counter() - t_prepare, say,
                             device=device, frame_stride=frame_stride, checkpoint_every=checkpoint_every,
                             checkpoint_interval_s=checkpoint_interval_s, force_average=force_average, usd=usd,
                             usd_color=usd_color, frame_compression=frame_compression, vtk=vtk,
                             keep_checkpoints=keep_checkpoints, cache_dir=cache_dir, plots=plots)
            run = _Run(experiment, model, state, solver, out, record, progress, say, background_writes, signals,
                       observers)
            record["status"] = "running"
            _opening(run, run.open_new)
            write_json(out / FILES["run_json"], record)
        except KeyboardInterrupt as exc:
            signum = signal_number(exc)
            record["status"] = "interrupted"
            write_json(out / FILES["run_json"], record)
            raise RunInterrupted(f"interrupted by {signal.Signals(signum).name} before the run started; "
                                 f"nothing to resume", out, signum, 0, False) from None
        except BaseException:
            record["status"] = "failed"
            write_json(out / FILES["run_json"], record)
            raise
        return run.loop(resumed_from=None)


class _Worlds(Observer):
    """The observers of every world of a packed model, fed as if each world ran alone: each
    sees its own :class:`LoopRun` (its model, state view and solver) with the forces on its own
    boundaries only (``boundaries[w]``: their indices in the packed model)."""

    wants_reactions = True

    def __init__(self, runs: Sequence[_Run], boundaries: Sequence[np.ndarray]) -> None:
        self.runs, self.boundaries = list(runs), list(boundaries)
        self.views = [LoopRun(model=r.model, state=r.state, solver=r.solver, dt=r.dt, step=0, steps=r.total_steps)
                      for r in self.runs]

    def _observers(self, w: int) -> list[Observer]:
        return [self.runs[w].steps_out, self.runs[w].frames]

    def _sync(self, run: LoopRun) -> None:
        for view, r, idx in zip(self.views, self.runs, self.boundaries):
            view.step, view.chunk_steps, view.chunk_start_time = run.step, run.chunk_steps, run.chunk_start_time
            view.force = None if run.force is None else run.force[:, idx]
            view.torque = None if run.torque is None else run.torque[:, idx]
            r.state.time, r.state.step_count = float(run.state.time), int(run.state.step_count)
            r.pass_step = run.step

    def steps_to_next(self, step: int) -> int | None:
        limits = [n for w in range(len(self.runs)) for o in self._observers(w)
                  if (n := o.steps_to_next(step)) is not None]
        return min(limits) if limits else None

    def start(self, run: LoopRun) -> None:
        self._sync(run)
        for w, view in enumerate(self.views):
            for o in self._observers(w):
                o.start(view)

    def observe(self, run: LoopRun) -> None:
        self._sync(run)
        for w, view in enumerate(self.views):
            for o in self._observers(w):
                o.observe(view)

    def observe_failed(self, run: LoopRun) -> None:
        self._sync(run)
        for w, view in enumerate(self.views):
            for o in self._observers(w):
                o.observe_failed(view)

    def end(self, run: LoopRun, error: BaseException | None, consistent: bool) -> None:
        self._sync(run)
        failed: BaseException | None = None
        for w, view in enumerate(self.views):
            for o in self._observers(w):
                try:
                    o.end(view, error, consistent)
                except BaseException as exc:  # noqa: BLE001 - every world's observers end; the first error is raised
                    failed = failed or exc
        if failed is not None:
            raise failed


def _packable(experiment: Any) -> str | None:
    """Why ``experiment`` cannot be a world of a packed model (None: it can)."""
    if not all(hasattr(experiment, a) for a in ("pass_builder", "pass_solver", "spec")):
        return "not a tool pass of a soil bin (no pass_builder)"
    return None


def pack_key(experiment: Any) -> str | None:
    """What experiments must share to run as worlds of one model (:func:`run_worlds`), as a
    string, before anything is built: the materials and their interactions, the contact
    conventions and pair forces, gravity, the run's time step and record interval, the opener's
    travel (its speed, entry and the bin's length set the pass's duration) and the particle
    sizes (with the materials, they set the time step). None where it cannot be packed
    (:func:`_packable`). Experiments of one key have the same time step and steps, as
    :func:`run_worlds` checks once they are built."""
    if _packable(experiment) is not None:
        return None
    import json

    cfg = experiment.config
    opener = {k: v for k, v in cfg.get("opener", {}).items() if k not in ("shape", "depth_m", "y_m")}
    layers = [{k: v for k, v in layer.items() if k in ("size", "shape", "material")} for layer in cfg.get("layers", [])]
    keep = {k: cfg.get(k) for k in ("conventions", "restitution_model", "materials", "interactions", "bonding",
                                    "gravity_m_per_s2", "run", "bin", "particle_scale", "scale", "soil_material",
                                    "openers")}
    return json.dumps({**keep, "opener": opener, "layers": layers}, sort_keys=True, default=str)


def check_worlds(worlds: Any) -> int:
    """``worlds`` (runs packed as worlds of one model at most) as an int, else
    :class:`ConfigError`: a whole number >= 1 (1: one run at a time)."""
    if isinstance(worlds, bool) or not isinstance(worlds, int) or worlds < 1:
        raise ConfigError(f"worlds = {worlds!r}: must be a whole number >= 1 (runs packed as worlds of one model "
                          f"at most; 1: one at a time)")
    return worlds


def world_batches(experiments: Sequence[Any], worlds: int) -> list[list[int]]:
    """The indices of ``experiments`` to run together as worlds of one model
    (:func:`run_worlds`): those of one :func:`pack_key`, in order, at most ``worlds`` at a
    time. An experiment that does not pack, or would be alone, is in no batch."""
    groups: dict[str, list[int]] = {}
    for k, e in enumerate(experiments):
        key = pack_key(e)
        if key is not None:
            groups.setdefault(key, []).append(k)
    return [members[i:i + worlds] for members in groups.values() for i in range(0, len(members), worlds)
            if len(members[i:i + worlds]) > 1]


def _world_contacts(experiment: Any, start: int, total: int, planes: np.ndarray,
                    meshes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The settled contacts of ``experiment``'s bed as the packed model numbers them: its
    particles from ``start``, its boundaries (``planes``, ``meshes``: their packed indices) after
    the ``total`` particles."""
    n = experiment.bed.count
    i, partner, history = experiment.bed.contacts.for_model(n)
    own = np.concatenate([planes, meshes])
    packed = np.where(partner < n, partner + start, total + own[np.maximum(partner - n, 0)])
    return np.asarray(i) + start, packed, history


def run_worlds(
    experiments: Sequence[Any],
    out_dirs: Sequence[str | os.PathLike],
    *,
    device: str = "cpu",
    frame_stride: int | None = None,
    force_average: int | None = None,
    frame_compression: str = FRAME_COMPRESSION.default,
    overwrite: bool = False,
    cache_dir: str | os.PathLike | None = None,
    builder: str | None = None,
    background_writes: bool = True,
    plots: bool = True,
    log: Callable[[str], None] | None = None,
) -> list[RunResult]:
    """Run ``experiments`` as worlds of one model, advanced together, each writing into its
    folder of ``out_dirs`` what :func:`run_experiment` writes there (``run.json`` says which
    world of how many under ``worlds``), less a trajectory, a VTK series and checkpoints.

    Many small runs (the conditions and seeds of a validation, the loop's signatures) share
    what a step costs whatever its size: on the CPU the launches' fixed costs, on a GPU the
    device that one small model leaves mostly idle (``benchmarks/bench_worlds.py``). Particles
    of different worlds never touch, and a world's walls and tool touch only its own particles
    (:meth:`ModelBuilder.add_builder`).

    The experiments are tool passes of soil beds (bonded or not) that share materials,
    interactions and pass (:func:`pack_key` groups them before they are built). Once built,
    those of one time step and number of steps go into one model, advanced together; a bed
    whose own bodies shorten its step (multi-sphere bodies) may give a model of its own. The
    packed state keeps the contacts of every world's settled bed, as :meth:`Experiment.prepare`
    does for one. Worlds keep no checkpoints (a world's contacts are the packed model's): an
    interrupted model is recorded as interrupted in every folder not complete yet and runs again
    from the start.

    Returns each world's :class:`RunResult`, in the order of ``experiments``.

    Raises:
        ConfigError: before anything runs, for bad options, a folder given twice, or an
            experiment that cannot be packed; once the worlds are built, for worlds whose
            materials or interactions do not match (the folders then say failed).
        RunInterrupted: SIGINT/SIGTERM (nothing to resume: run them again).
        SimulationError: the solver stopped: every world's folder not complete says failed
            (which world of the model went wrong is not known: run them one by one to find out).
    """
    say = _say(log)
    experiments, outs = list(experiments), [Path(d) for d in out_dirs]
    if not experiments or len(experiments) != len(outs):
        raise ConfigError(f"run_worlds: {len(experiments)} experiments and {len(outs)} folders: one folder each, "
                          f"at least one")
    if len({o.resolve() for o in outs}) != len(outs):
        raise ConfigError("run_worlds: out_dirs name a folder twice: one folder per world")
    for e in experiments:
        check_run_name(e.name)
        why = _packable(e)
        if why is not None:
            raise ConfigError(f"run_worlds: {e.name}: {why}; run it with run_experiment")
        for key, v in (("dt", e.dt), ("duration", e.duration)):
            if not (float(v) > 0 and math.isfinite(float(v))):
                raise ConfigError(f"{e.name}: {key} = {v!r} s: must be > 0")
        _check_analysis(e)
    _whole("frame_stride", frame_stride, 1)
    _whole("force_average", force_average, 1)
    check_plots(plots)
    check_frame_compression(frame_compression)
    builder = builder or getattr(experiments[0], "builder_name", None)
    _check_builder(builder)
    dev = check_device(device)
    with contextlib.ExitStack() as stack:
        folders = []
        for d in outs:
            out, lock = prepare_out_dir(d, overwrite, say)
            stack.enter_context(lock)
            remove_temporaries(out / FILES["checkpoints"])
            folders.append(out)
        records = [_new_record(e, builder, device, float(e.duration)) for e in experiments]
        for out, rec in zip(folders, records):
            write_json(out / FILES["run_json"], rec)
        with SignalGuard() as signals:
            results: list[RunResult] = [None] * len(experiments)  # type: ignore[list-item]
            pending = set(range(len(experiments)))
            try:
                say(f"run_worlds: preparing {len(experiments)} worlds on {dev} ...")
                t_prepare = _time.perf_counter()
                builders = [e.pass_builder(device, cache_dir, say) for e in experiments]
                models = [b.finalize(device) for b in builders]
                solvers = [e.pass_solver(m) for e, m in zip(experiments, models)]
                prepare_s = (_time.perf_counter() - t_prepare) / len(experiments)
                groups: dict[tuple[float, int], list[int]] = {}
                for k, e in enumerate(experiments):  # a time step of the bed's own (bodies) packs apart
                    groups.setdefault((float(e.dt), steps_for(float(e.duration), float(e.dt))), []).append(k)
                for (dt, total), members in groups.items():
                    packed = _open_worlds([experiments[k] for k in members], [builders[k] for k in members],
                                          [models[k] for k in members], [solvers[k] for k in members],
                                          [folders[k] for k in members], [records[k] for k in members], dt,
                                          prepare_s, signals, say, device=device, frame_stride=frame_stride,
                                          force_average=force_average, frame_compression=frame_compression,
                                          cache_dir=cache_dir, background_writes=background_writes, plots=plots)
                    for k, r in zip(members, _advance_worlds(*packed, dt, total, signals, say)):
                        results[k] = r
                        pending.discard(k)
            except (KeyboardInterrupt, RunInterrupted) as exc:
                for k in pending:
                    if records[k].get("status") != "interrupted":
                        records[k]["status"] = "interrupted"
                        write_json(folders[k] / FILES["run_json"], records[k])
                if isinstance(exc, RunInterrupted):
                    raise
                signum = signal_number(exc)
                raise RunInterrupted(f"interrupted by {signal.Signals(signum).name} before the worlds started; "
                                     f"nothing to resume", folders[0], signum, 0, False) from None
            except BaseException:
                for k in pending:
                    records[k]["status"] = "failed"
                    write_json(folders[k] / FILES["run_json"], records[k])
                raise
            return results


def _open_worlds(experiments: list[Any], builders: list[Any], models: list[Any], solvers: list[Any],
                 folders: list[Path], records: list[dict], dt: float, prepare_s: float, signals: SignalGuard,
                 say: Callable[[str], None], *, device: str, frame_stride: int | None, force_average: int | None,
                 frame_compression: str, cache_dir: str | os.PathLike | None, background_writes: bool,
                 plots: bool) -> tuple[list[_Run], list[np.ndarray], Any, Any, Any]:
    """One packed model of worlds of one time step: the model, its state (every bed's settled
    contacts) and solver, and each world's run with its files open; for :func:`_advance_worlds`."""
    from .builder import ModelBuilder
    from .solver import Solver

    many = ModelBuilder(gravity=builders[0].gravity)
    many.conventions = builders[0].conventions
    for b in builders:
        many.add_builder(b)
    model = many.finalize(device)
    state = model.state()
    solver = Solver(model, gather_pairs=experiments[0].spec.run.pair_forces == "gather")
    solver.check_time_step(dt)
    starts = np.concatenate([[0], np.cumsum([m.particle_count for m in models])]).astype(int)
    planes = np.cumsum([0] + [m.plane_count for m in models])
    meshes = model.plane_count + np.cumsum([0] + [m.mesh_count for m in models])
    boundaries, contacts = [], []
    for w, e in enumerate(experiments):
        own_planes, own_meshes = np.arange(planes[w], planes[w + 1]), np.arange(meshes[w], meshes[w + 1])
        boundaries.append(np.concatenate([own_planes, own_meshes]).astype(int))
        contacts.append(_world_contacts(e, int(starts[w]), model.particle_count, own_planes, own_meshes))
    state.load_contacts(*(np.concatenate(parts) for parts in zip(*contacts)))
    bonding = experiments[0].spec.bonding  # the pack key holds it: the same for every world
    if bonding.enabled:  # formed along the contact list, which never pairs particles of two worlds
        solver.form_bonds(state, gap=bonding.gap_m)
    runs = []
    for w, (e, out, rec) in enumerate(zip(experiments, folders, records)):
        view = ParticleRows(state, int(starts[w]), int(starts[w + 1]))
        _prepared_record(rec, e, models[w], view, solvers[w], prepare_s, say, device=device,
                         frame_stride=frame_stride, checkpoint_every=None, checkpoint_interval_s=None,
                         force_average=force_average, usd=False, usd_color=COLOR_MODES[0],
                         frame_compression=frame_compression, vtk=False, keep_checkpoints=1, cache_dir=cache_dir,
                         plots=plots)
        rec["worlds"] = {"count": len(experiments), "world": w, "particle_count": model.particle_count,
                         "folders": [str(f) for f in folders]}
        run = _Run(e, models[w], view, solvers[w], out, rec, False, say, background_writes, signals)
        rec["status"] = "running"
        _opening(run, run.open_new)
        write_json(out / FILES["run_json"], rec)
        runs.append(run)
    return runs, boundaries, model, state, solver


def _advance_worlds(runs: list[_Run], boundaries: list[np.ndarray], model: Any, state: Any, solver: Any, dt: float,
                    total: int, signals: SignalGuard, say: Callable[[str], None]) -> list[RunResult]:
    """:func:`run_worlds` once every world's files are open: the packed loop, then each
    world's last files."""
    worlds = _Worlds(runs, boundaries)
    loop = LoopRun(model=model, state=state, solver=solver, dt=dt, step=0, steps=total)
    with signals.defer():
        wall0 = _time.perf_counter()
        try:
            try:
                run_loop(solver, state, dt, [worlds], max_chunk=MAX_CHUNK, signals=signals, run=loop)
            finally:
                loop_s = _time.perf_counter() - wall0
            for r in runs:
                r.files.writer.drain()
        except KeyboardInterrupt as exc:
            signum = signal_number(exc)
            for r in runs:
                try:
                    r.files.writer.drain()
                finally:
                    r._close_files("interrupted")
                    r._update_record(status="interrupted", steps_completed=loop.step)
            raise RunInterrupted(f"interrupted by {signal.Signals(signum).name} at step {loop.step}/{total} of "
                                 f"{len(runs)} worlds; they keep no checkpoints: run them again",
                                 runs[0].out, signum, loop.step, False) from None
        except BaseException:
            for r in runs:
                r._failed()
            raise
        share = (_time.perf_counter() - wall0) / len(runs)  # each world's part of the packed loop
        solver_s = max(0.0, loop_s - sum(r.frames.write_time_s for r in runs)) / len(runs)
        results = []
        for r in runs:
            _add_timings(r.rec, {"pass": solver_s, "frames": r.frames.write_time_s, "checkpoints": 0.0,
                                 "writer_drain": share - loop_s / len(runs)})
            r._update_record(status="simulated", steps_completed=loop.step, wall_time_s=share)
            results.append(r.finish(share, None))
    if signals.pending is not None:
        say(f"warpdem: {signal.Signals(signals.pending).name} came while the last files were written: the runs "
            f"are complete")
    return results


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
    overrides the recorded one); a run whose every step is done ("simulated") goes straight to
    its last files. ``experiment`` defaults to the recorded builder applied to the recorded
    configuration (:data:`EXPERIMENT_BUILDERS`). Raises :class:`ConfigError` when there is
    nothing to resume."""
    say = _say(log)
    out = Path(out_dir)
    read_run_json(out)  # a folder that holds no run is not locked
    with RunLock.acquire(out, say):
        return _resume_locked(out, say, device, progress, experiment, background_writes)


def _resume_locked(out: Path, say: Callable[[str], None], device: str | None, progress: bool, experiment: Any,
                   background_writes: bool) -> RunResult:
    """:func:`resume` once its folder is locked."""
    rec = read_run_json(out)  # again: the run that held the lock may have changed it
    stale = remove_temporaries(out / FILES["checkpoints"])
    if stale:
        say(f"{out}: removed {len(stale)} unfinished checkpoint file(s) of a process killed while writing")
    if rec.get("status") == "complete":
        raise ConfigError(f"the run in {out} is already complete: nothing to resume")
    try:
        ckpt = latest_checkpoint(out / FILES["checkpoints"])
    except CheckpointError as exc:
        raise ConfigError(f"{out}: no readable checkpoint ({exc})") from None
    if ckpt is None or "model" not in rec:
        again = f"warpdem run ... --out {out}" + (" --overwrite" if "model" in rec else "")
        raise ConfigError(f"{out}: the run stopped before its first checkpoint (status {rec.get('status')!r}); "
                          f"start it again ({again})")
    o = rec["options"]
    device = device or o["device"]
    dev = check_device(device)
    _check_writers(o["usd"], o.get("vtk", False))
    check_frame_compression(o["frame_compression"], "options.frame_compression")
    if experiment is None:
        experiment = _experiment_from_record(rec, out / FILES["run_json"])
    with SignalGuard() as signals:
        try:
            say(f"{rec['name']}: resuming from step {ckpt.step}/{rec['total_steps']} on {dev} ...")
            t_prepare = _time.perf_counter()
            model, state, solver = experiment.prepare(device=device, cache_dir=o.get("cache_dir"), log=say)
            prepare_s = _time.perf_counter() - t_prepare
            if json_ready(model.describe()) != rec["model"]:
                raise ConfigError(f"{out}: the scene builds a different model from the one this run used "
                                  f"(Model.describe() differs); cannot resume")
            try:
                restore_checkpoint(ckpt, state, solver)
            except CheckpointError as exc:
                raise ConfigError(f"{ckpt.path}: {exc}") from None
            rec["device"] = str(model.device)
            _add_timings(rec, _preparation_timings(experiment.describe(), prepare_s))
            run = _Run(experiment, model, state, solver, out, rec, progress, say, background_writes, signals)
            _opening(run, run.open_resume, ckpt)
            rec["status"] = "running"
            rec.setdefault("resumes", []).append({"from_step": ckpt.step, "device": str(model.device),
                                                  "solver": solver.describe(),
                                                  "at": _time.strftime("%Y-%m-%dT%H:%M:%S")})
            write_json(out / FILES["run_json"], rec)
        except KeyboardInterrupt as exc:
            signum = signal_number(exc)
            raise RunInterrupted(f"interrupted by {signal.Signals(signum).name} while resuming; nothing changed: "
                                 f"resume again with: warpdem resume {out}", out, signum, ckpt.step, True) from None
        return run.loop(resumed_from=ckpt.step)
