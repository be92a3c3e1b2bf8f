"""The files a run writes while it goes -- per-step tool forces and frames (HDF5 results, USD
trajectory) and checkpoints -- as observers of the loop; every write goes through one
:class:`~warpdem.runner.writer.BackgroundWriter`.

Frames (particles and tool poses) are taken every ``frame_stride`` steps of the run, frame 0
being the state at its start, and copied off the device into a ring of host buffers without
stopping the solver (:class:`FrameWriter`); the tool force and torque of every step go to the writer in
blocks of :data:`STEP_BLOCK` steps. A checkpoint flushes both files first, then writes the
complete state (atomically) with the numbers of steps and frames the files then hold: resuming
cuts the files back to them.
"""
from __future__ import annotations

import os
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import warp as wp

from ..device_arrays import host_copy
from ..io.checkpoint import snapshot, write_snapshot
from ..io.hdf5 import ResultsFile
from ..io.usd import UsdTrajectory, speed_scale
from ..kernels.integration import boundary_kinematics
from .loop import LoopRun, Observer
from .writer import BackgroundWriter, WriterFailed

__all__ = ["FRAME_BUFFERS", "STEP_BLOCK", "Checkpointer", "FrameBuffer", "FrameRing", "FrameWriter", "RunFiles",
           "StepForceWriter", "bond_counts"]

STEP_BLOCK = 1024
"""Per-step tool data go to the writer in blocks of this many steps."""

FRAME_BUFFERS = 3
"""Frames in flight at most between the solver and the writer (:class:`FrameWriter`'s ring):
one being written, one waiting in the writer's queue, one being copied."""

PARTICLE_FRAME_ARRAYS = ("position", "velocity", "angular_velocity")
"""The particle arrays of a frame (``wp.vec3`` each, one entry per particle)."""

_ABANDON_POLL_S = 0.05  # how often a full ring looks whether the writer has failed meanwhile


def bond_counts(state: Any) -> tuple[int, int] | None:
    """(broken, formed) bonds when the state has bonds (``State.bonds_broken``,
    ``State.bond_total``), else None."""
    total, broken = getattr(state, "bond_total", None), getattr(state, "bonds_broken", None)
    if total is None or broken is None or int(total) <= 0:
        return None
    return int(broken), int(total)


class RunFiles:
    """The results file and the trajectory of one run (either may be None) and their writer."""

    def __init__(self, writer: BackgroundWriter) -> None:
        self.writer = writer
        self.h5: ResultsFile | None = None
        self.usd: UsdTrajectory | None = None

    def create(self, h5_path: os.PathLike, usd_path: os.PathLike | None, model: Any, record: dict,
               bonds_total: int | None) -> None:
        """New files for a run of ``model`` (``usd_path`` None: no trajectory) described by its
        run record ``record`` (``name``, ``options``, ``dt_s``, ``total_steps``, ``config``,
        ``model``, ``solver``, ``experiment``, ``primary_tool``, ``start_time_s``);
        ``bonds_total``: bonds at the start (None: no bond series)."""
        from .. import __version__

        o, dt = record["options"], float(record["dt_s"])
        names = list(model.mesh_names) if model.mesh_count else []
        verts, idx = list(model.mesh_vertices), list(model.mesh_indices)
        particles = {
            "radius": host_copy(model.particle_radius).astype(np.float32),
            "tag": model.particle_tag.copy(),
            "material": host_copy(model.particle_material),
            "mass": model.particle_mass.copy(),
        }
        if model.particle_volume is not None:
            particles["volume"] = np.asarray(model.particle_volume, dtype=np.float64)
        self.h5 = ResultsFile.create(
            h5_path,
            attrs={"warpdem_version": __version__, "warp_version": wp.__version__,
                   "scene_name": record["name"], "device": str(model.device), "dt_s": dt,
                   "frame_stride": int(o["frame_stride"]), "force_average_steps": int(o["force_average"]),
                   "total_steps": int(record["total_steps"])},
            json_attrs={"config": record["config"], "model": record["model"], "solver": record["solver"],
                        "experiment": record["experiment"], "options": o},
            tool_names=names, tool_vertices=verts, tool_indices=idx,
            primary_tool=record["primary_tool"] or "", particles=particles, bonds_total=bonds_total,
            frame_compression=o["frame_compression"], contact_forces=bool(o.get("vtk")),
        )
        if usd_path is not None:
            self.usd = UsdTrajectory.create(
                usd_path, radii=particles["radius"], tags=particles["tag"], tool_names=names,
                tool_vertices=verts, tool_indices=idx, frames_per_second=1.0 / (int(o["frame_stride"]) * dt),
                color=o["usd_color"], speed_max=speed_scale(getattr(model, "mesh_motion", [])),
                metadata={"warpdem_version": __version__, "scene": record["name"], "dt_s": dt,
                          "frame_stride": int(o["frame_stride"]), "time_offset_s": record["start_time_s"]},
            )

    def reopen_results(self, h5_path: os.PathLike, steps: int, frames: int) -> None:
        """The results file of a run to continue from a checkpoint that holds ``steps`` steps
        and ``frames`` frames, cut back to them."""
        self.h5 = ResultsFile.reopen(h5_path, steps=steps, frames=frames)

    def reopen_trajectory(self, usd_path: os.PathLike, model: Any, color: str, frames: int) -> None:
        """The trajectory of a run of ``model`` coloured by ``color``, cut back to ``frames``."""
        self.usd = UsdTrajectory.reopen(usd_path, frames, color, speed_scale(getattr(model, "mesh_motion", [])))

    def write_frame(self, frame: dict) -> None:
        """Append ``frame`` to the results file and, when there is one, the trajectory."""
        self.h5.append_frame(frame)
        if self.usd is not None:
            self.usd.write_frame(frame)

    def sync(self) -> None:
        """Everything written so far onto the disk."""
        self.h5.flush()
        if self.usd is not None:
            self.usd.save()

    def close(self, status: str, steps_completed: int) -> None:
        """Finish pending writes and close both files (idempotent); the results file records
        ``status`` and ``steps_completed``."""
        try:
            self.writer.drain()  # the queued writes still use the files
        finally:
            self.writer.close()  # its thread has ended: no write of it can still use the files
            h5, usd, self.h5, self.usd = self.h5, self.usd, None, None
            try:
                if h5 is not None:
                    try:
                        h5.set_status(status, steps_completed=steps_completed)
                    finally:
                        _close_results(h5)
            finally:
                if usd is not None:
                    usd.close()


def _close_results(h5: ResultsFile) -> None:
    """Close ``h5``; where its last flush fails (a full disk) the handle is released all the
    same, or the HDF5 library would try that flush again as the process ends, and crash."""
    try:
        h5.close()
    except BaseException:
        f = getattr(h5, "_f", None)
        if f is not None:
            try:
                f.close()
            except Exception:  # noqa: BLE001 - the flush's error is the one raised
                pass
            h5._f = None
        raise


class StepForceWriter(Observer):
    """The force (N) and torque (N m) on every tool mesh at every step, with the time at the
    start of each step (s, summed as the device sums it), appended to the results file in
    blocks of :data:`STEP_BLOCK` steps."""

    def __init__(self, files: RunFiles, model) -> None:
        self.files = files
        self.lo, self.hi = model.plane_count, model.boundary_count
        self.wants_reactions = self.hi > self.lo  # without tool meshes the rows only hold times
        m = self.hi - self.lo
        self._t = np.empty(STEP_BLOCK, dtype=np.float64)
        self._f = np.empty((STEP_BLOCK, m, 3), dtype=np.float32)
        self._q = np.empty((STEP_BLOCK, m, 3), dtype=np.float32)
        self._n = 0

    def steps_to_next(self, step: int) -> int:
        """Steps left until the block is full."""
        return STEP_BLOCK - self._n

    def observe(self, run: LoopRun) -> None:
        """Keep each step of the chunk (time, mesh forces and torques); a full block is flushed."""
        k, done = self._n, run.chunk_steps
        t = run.chunk_start_time
        for row in range(done):  # the time before each step, summed as the device sums it
            self._t[k + row] = t
            t += run.dt
        if self.hi > self.lo and done:
            self._f[k:k + done] = run.force[:, self.lo:self.hi]
            self._q[k:k + done] = run.torque[:, self.lo:self.hi]
        self._n = k + done
        if self._n == STEP_BLOCK:
            self.flush()

    def observe_failed(self, run: LoopRun) -> None:
        """The steps of the advance call that failed are kept like any others."""
        self.observe(run)

    def flush(self) -> None:
        """Hand the steps kept so far to the writer, to append to the results file."""
        k = self._n
        if k:
            self.files.writer.submit(self.files.h5.append_steps, self._t[:k].copy(), self._f[:k].copy(),
                                     self._q[:k].copy(), path=self.files.h5.path)
            self._n = 0

    def end(self, run: LoopRun, error: BaseException | None, consistent: bool) -> None:
        """Flush the steps kept: every step done before an error is kept too (those of the
        advance call that failed included, :meth:`observe_failed`); nothing once the writer
        failed."""
        if error is None or not self.files.writer.failed:
            self.flush()


class FrameRing:
    """A fixed set of frame buffers, each out from :meth:`acquire` until :meth:`release`: a
    buffer is handed out again only once whoever took it has given it back, so that a frame
    still being copied or written is never overwritten. Thread-safe (the writer thread
    releases)."""

    def __init__(self, buffers: Sequence[Any]) -> None:
        if not buffers:
            raise ValueError("a frame ring needs at least one buffer")
        self.size = len(buffers)
        self._free = deque(buffers)
        self._cond = threading.Condition()

    @property
    def in_flight(self) -> int:
        """Buffers handed out and not yet released."""
        with self._cond:
            return self.size - len(self._free)

    def acquire(self, abandoned: Callable[[], bool] = lambda: False) -> Any:
        """The buffer free the longest, waiting while every one is out. ``abandoned`` is asked
        while waiting: once it says True (the writer failed, so the buffers out will never come
        back) :class:`WriterFailed` is raised instead of waiting for ever."""
        with self._cond:
            while not self._free:
                if abandoned():
                    raise WriterFailed("the writer failed while every frame buffer was in flight")
                self._cond.wait(_ABANDON_POLL_S)
            return self._free.popleft()

    def release(self, buf: Any) -> None:
        """Give ``buf`` back: it may be handed out again."""
        with self._cond:
            self._free.append(buf)
            self._cond.notify()


@dataclass
class FrameBuffer:
    """The host copy of one frame (:class:`FrameWriter`): the particles' ``position``,
    ``velocity`` and ``angular_velocity`` (``wp.vec3``, N), the tool poses ``tool_pose``
    (``wp.transform``, M) and ``bonds_broken`` (1), pinned host arrays on CUDA; ``copied`` the
    event recorded after their copy (None on the CPU, where the copies are done when issued)."""

    arrays: dict[str, wp.array]
    copied: wp.Event | None


class FrameWriter(Observer):
    """Particles (positions, velocities, angular velocities) and tool poses every ``every``
    steps, to the results file and the trajectory; ``frames`` counts the frames written and
    ``write_time_s`` the seconds the solver's thread spent handing them to the writer.

    With ``buffers`` > 0 a frame is copied into one of a ring (:class:`FrameRing`) of that many
    host buffers (pinned on CUDA) without stopping the solver: on CUDA the device arrays are
    first copied, on the solver's stream, into contiguous device staging arrays, then from
    those, on a copy stream of the writer's own, into the buffer. The solver's thread hands a
    buffer to the writer thread once that copy's event has completed (it looks after every
    advance call, and waits for the oldest only when it needs a buffer and none is free, or
    when a checkpoint or the loop's end needs every frame in the files); the writer thread
    writes it and gives it back. Only the solver's thread touches CUDA events: Warp refuses to
    synchronize one from another thread while the solver captures a graph. ``buffers`` = 0: each frame is copied to
    the host at once (:func:`host_copy`, which waits for the device), the reference path. Both
    write the same bytes. On the CPU the ring runs the same hand-over with plain copies.
    """

    # Why a staging copy on the solver's stream, rather than the copy stream reading the state
    # itself: the solver overwrites the state arrays in the first step of the next chunk, so a
    # copy straight from them would make the solver's stream wait for the whole transfer to the
    # host (three arrays of 12 bytes per particle: 10 MB at 286 k particles, over PCIe) before
    # every chunk after a frame, and positions are a strided view (lanes of particle_sphere)
    # that cannot be copied to the host as one block anyway. The device-to-device staging copy runs at device
    # bandwidth (microseconds) in stream order before the next step, so the state is free again
    # at once; the transfer to the host then overlaps the next chunk. One staging set serves the
    # ring: its next fill waits (on the device, not the host) for the event of the previous
    # frame's transfer out of it, which has long finished when the next frame comes.

    def __init__(self, files: RunFiles, model, solver, every: int, frames: int, bonds: bool,
                 buffers: int = FRAME_BUFFERS, contact_forces: bool = False) -> None:
        self.files, self.model, self.solver = files, model, solver
        # the particle arrays of a frame: with contact_forces also each particle's contact force
        self.keys = PARTICLE_FRAME_ARRAYS + (("contact_force",) if contact_forces else ())
        self.every = int(every)
        self.frames, self.bonds = int(frames), bonds
        self.write_time_s = 0.0
        self.m = model.mesh_count
        dev = model.device
        if self.m:
            self._pose = wp.zeros(self.m, dtype=wp.transform, device=dev)
            self._lin = wp.zeros(self.m, dtype=wp.vec3, device=dev)
            self._ang = wp.zeros(self.m, dtype=wp.vec3, device=dev)
            self._clock = wp.zeros(1, dtype=wp.float64, device=dev)
        self.ring: FrameRing | None = None
        if int(buffers) < 0:
            raise ValueError(f"buffers = {buffers!r}: must be >= 0")
        if buffers:
            n = model.particle_count
            cuda = dev.is_cuda
            self._staging = self._frame_arrays(n, dev, pinned=False) if cuda else None
            self._staged = wp.Event(dev) if cuda else None
            self._copy_stream = wp.Stream(dev) if cuda else None
            self._last_copy: wp.Event | None = None  # the newest frame's transfer out of the staging arrays
            self.ring = FrameRing([FrameBuffer(self._frame_arrays(n, "cpu", pinned=cuda),
                                               wp.Event(dev) if cuda else None) for _ in range(int(buffers))])
        self._copying: deque[tuple[FrameBuffer, int, float]] = deque()  # copies issued, not yet handed over

    def _frame_arrays(self, n: int, device: Any, pinned: bool) -> dict[str, wp.array]:
        out = {k: wp.empty(n, dtype=wp.vec3, device=device, pinned=pinned) for k in self.keys}
        out["tool_pose"] = wp.empty(self.m, dtype=wp.transform, device=device, pinned=pinned)
        out["bonds_broken"] = wp.empty(1, dtype=wp.int32, device=device, pinned=pinned)
        return out

    def _tool_poses(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        if not self.m:
            return np.zeros((0, 3)), np.zeros((0, 4))
        self.solver.boundary_kinematics(t, self._pose, self._lin, self._ang)
        return _split_pose(host_copy(self._pose))

    def write(self, state: Any, step: int) -> None:
        """The frame of ``state`` after ``step`` steps of the run."""
        t0 = time.perf_counter()
        try:
            if self.ring is None:
                self._write_now(state, step)
            else:
                self._write_through_ring(state, step)
            self.frames += 1
        finally:
            self.write_time_s += time.perf_counter() - t0

    def _write_now(self, state: Any, step: int) -> None:
        pos, rot = self._tool_poses(state.time)
        frame = {
            "step": step, "time": float(state.time), "position": host_copy(state.particle_q),
            "velocity": host_copy(state.particle_qd), "angular_velocity": host_copy(state.particle_omega),
            "tool_position": pos, "tool_orientation": rot,
        }
        if self.bonds:
            frame["bonds_broken"] = bond_counts(state)[0]
        if "contact_force" in self.keys:
            frame["contact_force"] = host_copy(state.particle_f)
        self.files.writer.submit(self.files.write_frame, frame, path=self.files.h5.path)

    def _write_through_ring(self, state: Any, step: int) -> None:
        writer = self.files.writer
        self.hand_over(wait=self.ring.in_flight == self.ring.size)
        try:
            buf = self.ring.acquire(lambda: writer.failed)
        except WriterFailed:
            writer.drain()  # raises the writer's own error when it is still to be reported
            raise
        try:
            self._copy(state, buf)
        except BaseException:
            self.ring.release(buf)  # no frame of it will be written
            raise
        self._copying.append((buf, step, float(state.time)))

    def hand_over(self, wait: bool = True) -> None:
        """Give the writer every frame whose copy to the host has completed, in order; with
        ``wait``, every frame taken, waiting for its copy. On the solver's thread, between
        advance calls."""
        while self._copying:
            buf, step, time_s = self._copying[0]
            if buf.copied is not None and not buf.copied.is_complete:
                if not wait:
                    return
                wp.synchronize_event(buf.copied)
            self._copying.popleft()
            try:
                self.files.writer.submit(self._write_buffer, buf, step, time_s, path=self.files.h5.path)
            except BaseException:
                self.ring.release(buf)
                raise

    def _copy(self, state: Any, buf: FrameBuffer) -> None:
        """Issue the copies of the frame of ``state`` into ``buf`` (see the class's comment)."""
        sources = {"position": state.particle_q, "velocity": state.particle_qd,
                   "angular_velocity": state.particle_omega, "contact_force": state.particle_f}
        sources = {k: sources[k] for k in self.keys}
        staging = self._staging if self._staging is not None else buf.arrays
        if self._staging is not None and self._last_copy is not None:
            wp.get_stream(self.model.device).wait_event(self._last_copy)
        for k, src in sources.items():
            wp.copy(staging[k], src)
        if self.m:
            self._clock.fill_(state.time)
            wp.launch(boundary_kinematics, dim=self.m, device=self.model.device,
                      inputs=[self._clock, self.model.mesh_paths],
                      outputs=[staging["tool_pose"], self._lin, self._ang])
        if self.bonds:
            wp.copy(staging["bonds_broken"], state.bond_broken_count)
        if self._staging is None:
            return
        wp.get_stream(self.model.device).record_event(self._staged)
        self._copy_stream.wait_event(self._staged)
        for k, dst in buf.arrays.items():
            wp.copy(dst, staging[k], stream=self._copy_stream)
        self._last_copy = self._copy_stream.record_event(buf.copied)

    def _write_buffer(self, buf: FrameBuffer, step: int, time_s: float) -> None:
        """On the writer's thread: write the frame of ``buf`` (its copy has completed), give it
        back."""
        try:
            a = buf.arrays
            pos, rot = _split_pose(a["tool_pose"].numpy()) if self.m else (np.zeros((0, 3)), np.zeros((0, 4)))
            frame = {"step": step, "time": time_s, **{k: a[k].numpy() for k in self.keys},
                     "tool_position": pos, "tool_orientation": rot}
            if self.bonds:
                frame["bonds_broken"] = int(a["bonds_broken"].numpy()[0])
            self.files.write_frame(frame)
        finally:
            self.ring.release(buf)

    def observe(self, run: LoopRun) -> None:
        """Hand the frames whose copies have completed to the writer; write a frame at each
        stride."""
        if self.ring is not None:
            self.hand_over(wait=False)
        if self.due(run):
            self.write(run.state, run.step)

    def end(self, run: LoopRun, error: BaseException | None, consistent: bool) -> None:
        """Every frame taken goes to the writer."""
        if self.ring is not None:
            self.hand_over()


def _split_pose(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tool positions (M, 3) and orientations (M, 4, quaternion x, y, z, w) of host tool
    transforms (M, 7), as float64."""
    x = np.asarray(pose).astype(np.float64)
    return x[:, :3], x[:, 3:7]


class Checkpointer(Observer):
    """A checkpoint every ``every`` steps of the run (0: no stride) or, with ``interval_s``, at
    the first state it sees once ``interval_s`` seconds of wall-clock time (``clock``) have
    passed since the last one, before the run's last step; one at the last
    step when the loop ends normally (so that a failure while the run's last files are written
    loses no step), and one when the loop ends early with a consistent state (a signal, an
    observer failing), unless one was just written at that step. Each is written behind the
    step data kept by ``step_forces`` (handed to the writer first) and the files' sync, as
    ``checkpoints/step_<step>.npz`` with ``keep`` kept; it records beside the state the numbers
    of steps and frames (of ``frames``) the files then hold. ``write_time_s`` counts the seconds
    the solver's thread spent on them (the state's copy to the host, the writer's queue)."""

    def __init__(self, files: RunFiles, folder: Path, every: int, steps: int, keep: int,
                 step_forces: StepForceWriter, frames: FrameWriter, log: Callable[[str], None],
                 last: int | None = None, interval_s: float | None = None,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.files, self.folder, self.every, self.steps, self.keep = files, folder, int(every), steps, keep
        self.step_forces, self.frames, self.log = step_forces, frames, log
        self.last = last  # step of the newest checkpoint
        self.interval_s, self.clock = interval_s, clock
        self._since = clock()  # wall-clock time of the newest checkpoint, or of the loop's start
        self.write_time_s = 0.0

    def write(self, run: LoopRun) -> None:
        """Queue the checkpoint of the state after ``run.step`` steps, behind the step data and
        the files' sync."""
        t0 = time.perf_counter()
        try:
            self.step_forces.flush()
            self.frames.hand_over()  # the checkpoint counts the frames the files hold
            # data files first, then the checkpoint that points into them
            self.files.writer.submit(self.files.sync, path=self.files.h5.path)
            extra = {"pass_step": run.step, "frames": self.frames.frames, "time_s": float(run.state.time)}
            payload = snapshot(run.step, run.state, run.solver, extra=extra)
            self.files.writer.submit(write_snapshot, self.folder, payload, self.keep, path=self.folder)
            self.last = run.step
            self._since = self.clock()
        finally:
            self.write_time_s += time.perf_counter() - t0

    def start(self, run: LoopRun) -> None:
        """The wall-clock interval counts from the loop's start."""
        self._since = self.clock()

    def observe(self, run: LoopRun) -> None:
        """Write a checkpoint at each stride, or once the wall-clock interval has passed, before
        the run's last step."""
        if run.step >= self.steps or run.chunk_steps == 0:
            return
        if self.due(run) or (self.interval_s is not None and self.clock() - self._since >= self.interval_s):
            self.write(run)

    def end(self, run: LoopRun, error: BaseException | None, consistent: bool) -> None:
        """Write a checkpoint of the last step, or of the state an early end left consistent,
        unless one was written at this step; at an early end a failure to write it is logged,
        not raised (the error that ended the loop is the one to report)."""
        if not consistent or self.last == run.step:
            return
        if error is not None and self.files is not None and self.files.writer.failed:
            return  # a failed writer writes nothing more: the newest checkpoint is the one to resume
        if error is None:
            self.write(run)
            return
        try:
            self.write(run)  # keep everything done so far
        except BaseException as err:  # noqa: BLE001 - report; the files still get closed
            self.log(f"warpdem: could not finish writing at the interrupt ({err!r})")
