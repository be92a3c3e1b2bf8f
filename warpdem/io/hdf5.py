"""HDF5 results file of one run (h5py, imported lazily).

Layout (SI units; ``S`` steps, ``F`` frames, ``N`` particles, ``M`` tool meshes)::

    /                         attrs: format, warpdem_version, warp_version, h5py_version,
                                     scene_name, device, dt_s, frame_stride, force_average_steps,
                                     status ("running" | "interrupted" | "failed" | "complete"),
                                     steps_completed, config_json (the full scene configuration),
                                     model_json (Model.describe()), solver_json
                                     (Solver.describe()), experiment_json
                                     (Experiment.describe()), options_json, metrics_json
    /tools                    attrs: names (M mesh names), primary (the tool the metrics use)
      step_time     (S,)      f8  time at the start of each step (s): the force of a step is
                                  computed from the positions at that time
      step_force    (S, M, 3) f4  force the soil exerts on each mesh, every step (N)
      step_torque   (S, M, 3) f4  torque about each mesh's origin, every step (N m)
      time          (T,)      f8  end of each block of force_average_steps steps (s)
      force         (T, M, 3) f8  mean force over the block (N)   -- what forces.csv holds
      torque        (T, M, 3) f8  mean torque over the block (N m)
      mesh{i}/vertices, mesh{i}/indices   tool geometry in the mesh's own frame (attr name)
    /particles                static: radius (N,) f4 (m), tag (N,) i4, material (N,) i4, mass (N,) f4 (kg)
    /frames                   one row per frame (every frame_stride steps, frame 0 = start of the pass)
      step (F,) i8, time (F,) f8 (s)
      position (F, N, 3) f4 (m), velocity (F, N, 3) f4 (m/s), angular_velocity (F, N, 3) f4 (rad/s)
                                  chunked one frame (up to 65536 particles) per chunk, compressed
                                  by the filter that /frames's attr frame_compression names
                                  (:data:`FRAME_COMPRESSION`)
      tool_position (F, M, 3) f8 (m), tool_orientation (F, M, 4) f8 (quaternion x, y, z, w)
      bonds_broken (F,) i8        only when the model has bonds (attr bonds_total)
      contact_force (F, N, 3) f4  only with ``contact_forces`` (a run with vtk): the contact
                                  forces on each particle in the step before the frame (N)
    /final                    position, velocity, angular_velocity of the last state; attrs time_s, step
    /metrics                  attrs: every metric of analysis.pass_metrics (NaN where undefined;
                              null in metrics_json)

``time``/``force``/``torque`` and ``/metrics`` are written when the run completes; the per-step
series and the frames grow as the run goes and are flushed at every checkpoint.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError
from ..params import Parameter
from .run_folder import json_ready

FORMAT = "warpdem-results/1"
_STEP_CHUNK = 4096
_MAX_CHUNK_PARTICLES = 65536

PLUGIN_FILTERS = ("blosc2-lz4", "zstd")
"""Frame filters that come from hdf5plugin (``pip install warpdem[fast-io]``)."""

FRAME_COMPRESSION = Parameter(
    default="none",
    choices=("none", "lzf", "gzip", *PLUGIN_FILTERS),
    doc="HDF5 filter of the frames' position, velocity and angular_velocity: none, lzf (+ shuffle), gzip "
        "(level 4 + shuffle), or through hdf5plugin blosc2-lz4 (Blosc2's own shuffle) and zstd (level 3 + "
        "shuffle). Default none: the only filter of the required dependencies fast enough for the writer "
        "thread to keep up with a GPU pass, which at paper size saves a frame every 20-60 ms; lzf and gzip "
        "take about 120 and 260 ms per frame there (benchmarks/bench_frames.py). The cost is size: 12 "
        "bytes per particle and array, about 1.2 times gzip's and 1.1 times lzf's on a bed's frames. zstd "
        "keeps up as well at gzip's size, where hdf5plugin is installed.",
)
"""The frame filter: declared once, checked by :func:`check_frame_compression`."""


def check_frame_compression(value: Any, key: str = "frame_compression") -> str:
    """``value`` if it is one of :data:`FRAME_COMPRESSION`'s choices whose library is installed
    (hdf5plugin for :data:`PLUGIN_FILTERS`, imported here), else :class:`ConfigError` naming
    ``key``, the value and the allowed values."""
    if not isinstance(value, str):
        raise ConfigError(f"{key} = {value!r}: must be one of "
                          + ", ".join(repr(c) for c in FRAME_COMPRESSION.choices))
    FRAME_COMPRESSION.check(key, value)
    if value in PLUGIN_FILTERS and _hdf5plugin() is None:
        usable = [c for c in FRAME_COMPRESSION.choices if c not in PLUGIN_FILTERS]
        raise ConfigError(f"{key} = {value!r}: needs hdf5plugin, which is not installed (pip install hdf5plugin, "
                          f"or warpdem[fast-io]); allowed without it: " + ", ".join(repr(c) for c in usable))
    return value


def available_frame_compressions() -> tuple[str, ...]:
    """The frame filters usable here: the h5py built-ins, and hdf5plugin's when it is installed."""
    have = _hdf5plugin() is not None
    return tuple(c for c in FRAME_COMPRESSION.choices if have or c not in PLUGIN_FILTERS)


def _hdf5plugin() -> Any:
    """hdf5plugin (importing it registers its filters with HDF5 for every h5py file), or None."""
    try:
        import hdf5plugin
    except ImportError:
        return None
    return hdf5plugin


def _frame_filter(name: str) -> dict[str, Any]:
    """``create_dataset`` keywords of the frame filter ``name`` (checked)."""
    check_frame_compression(name)
    if name == "none":
        return {}
    if name == "lzf":
        return {"compression": "lzf", "shuffle": True}
    if name == "gzip":
        return {"compression": "gzip", "compression_opts": 4, "shuffle": True}
    plugin = _hdf5plugin()
    if name == "blosc2-lz4":
        return dict(plugin.Blosc2(cname="lz4", clevel=5, filters=plugin.Blosc2.SHUFFLE))
    return {"shuffle": True, **plugin.Zstd(clevel=3)}


def _load_frame_filter(h5: Any, path: str | os.PathLike) -> None:
    """Import hdf5plugin when the open file ``h5``'s frames need it (HDF5 looks a filter up when
    a chunk is read or written, so after opening is soon enough)."""
    if "frames" not in h5:
        return
    name = _text(h5["frames"].attrs.get("frame_compression", "gzip"))
    if name in PLUGIN_FILTERS and _hdf5plugin() is None:
        raise ConfigError(f"{path}: its frames use the hdf5plugin filter {name!r}: pip install hdf5plugin "
                          f"(or warpdem[fast-io]) to read them")


def require_h5py() -> Any:
    """The h5py module, or :class:`~warpdem.errors.ConfigError` saying how to install it."""
    try:
        import h5py
    except ImportError:
        from ..errors import ConfigError

        raise ConfigError("h5py is not installed: pip install h5py (needed for the results file)") from None
    return h5py


def _json(obj: Any) -> str:
    """Strict JSON (NaN -> null), as ``run.json`` and ``metrics.json``."""
    return json.dumps(json_ready(obj), sort_keys=True, allow_nan=False)


class ResultsFile:
    """Writer of the results file. Use :meth:`create` for a new run, :meth:`reopen` to continue
    after a checkpoint. Only reads the arrays it is given."""

    def __init__(self, path: str | os.PathLike, handle: Any) -> None:
        self.path = Path(path)
        self._f = handle

    # -- opening ---------------------------------------------------------------------------
    @classmethod
    def create(
        cls,
        path: str | os.PathLike,
        *,
        attrs: dict[str, Any],
        json_attrs: dict[str, Any],
        tool_names: list[str],
        tool_vertices: list[np.ndarray],
        tool_indices: list[np.ndarray],
        primary_tool: str,
        particles: dict[str, np.ndarray],
        bonds_total: int | None = None,
        frame_compression: str = FRAME_COMPRESSION.default,
        contact_forces: bool = False,
    ) -> ResultsFile:
        """Create the results file at ``path`` with the layout of the module docstring, empty
        series and no frames.

        Args:
            path: the file to create (replaced if it exists).
            attrs: root attributes, written as they are.
            json_attrs: root attributes written as JSON, each as ``<key>_json``.
            tool_names: the M tool mesh names.
            tool_vertices: each mesh's vertices (m) in its own frame, shape (V, 3).
            tool_indices: each mesh's triangles as vertex indices, shape (T, 3) or (3 T,).
            primary_tool: the tool the metrics use.
            particles: the static particle arrays (radius (m), tag, material, mass (kg), volume
                (m^3, where the model gives it: :attr:`warpdem.model.Model.particle_volume`)), each
                of shape (N,).
            bonds_total: bonds at the start of the pass; a ``bonds_broken`` frame series is
                kept when non-zero.
            frame_compression: the frames' filter, one of :data:`FRAME_COMPRESSION`'s choices;
                written as /frames's attr ``frame_compression``.
            contact_forces: keep a ``contact_force`` frame series too: the sum of the contact
                forces (particles, walls, tools, bonds; N) on each particle in the step before
                the frame.

        Returns:
            The open file.
        """
        h5py = require_h5py()
        frame_filter = _frame_filter(frame_compression)
        f = h5py.File(path, "w", libver=("v108", "latest"))  # v108: attributes above 64 kB allowed
        try:
            f.attrs["format"] = FORMAT
            f.attrs["h5py_version"] = h5py.__version__
            f.attrs["status"] = "running"
            f.attrs["steps_completed"] = 0
            for k, v in attrs.items():
                f.attrs[k] = v
            for k, v in json_attrs.items():
                f.attrs[f"{k}_json"] = _json(v)
            n = len(next(iter(particles.values())))
            m = len(tool_names)
            g = f.create_group("particles")
            for k, v in particles.items():
                g.create_dataset(k, data=v)
            t = f.create_group("tools")
            t.attrs["names"] = list(tool_names)
            t.attrs["primary"] = primary_tool
            for i, (name, v, ix) in enumerate(zip(tool_names, tool_vertices, tool_indices)):
                mg = t.create_group(f"mesh{i}")
                mg.attrs["name"] = name
                mg.create_dataset("vertices", data=np.asarray(v, dtype=np.float64))
                mg.create_dataset("indices", data=np.asarray(ix, dtype=np.int32).reshape(-1, 3))
            t.create_dataset("step_time", shape=(0,), maxshape=(None,), dtype="f8", chunks=(_STEP_CHUNK,))
            for k in ("step_force", "step_torque"):
                t.create_dataset(k, shape=(0, m, 3), maxshape=(None, m, 3), dtype="f4",
                                 chunks=(_STEP_CHUNK, max(m, 1), 3), compression="gzip", shuffle=True)
            fr = f.create_group("frames")
            fr.attrs["frame_compression"] = frame_compression
            fr.create_dataset("step", shape=(0,), maxshape=(None,), dtype="i8", chunks=(1024,))
            fr.create_dataset("time", shape=(0,), maxshape=(None,), dtype="f8", chunks=(1024,))
            # equal chunks of at most _MAX_CHUNK_PARTICLES: HDF5 stores an edge chunk whole, which
            # an unfiltered frame would pay for in bytes
            pieces = max(1, -(-n // _MAX_CHUNK_PARTICLES))
            chunk = (1, max(1, -(-n // pieces)), 3)
            for k in ("position", "velocity", "angular_velocity", *(("contact_force",) if contact_forces else ())):
                fr.create_dataset(k, shape=(0, n, 3), maxshape=(None, n, 3), dtype="f4", chunks=chunk,
                                  **frame_filter)
            fr.create_dataset("tool_position", shape=(0, m, 3), maxshape=(None, m, 3), dtype="f8",
                              chunks=(256, max(m, 1), 3))
            fr.create_dataset("tool_orientation", shape=(0, m, 4), maxshape=(None, m, 4), dtype="f8",
                              chunks=(256, max(m, 1), 4))
            if bonds_total:
                d = fr.create_dataset("bonds_broken", shape=(0,), maxshape=(None,), dtype="i8", chunks=(1024,))
                d.attrs["bonds_total"] = int(bonds_total)
            f.flush()
        except BaseException:
            f.close()
            raise
        return cls(path, f)

    @classmethod
    def reopen(cls, path: str | os.PathLike, steps: int, frames: int) -> ResultsFile:
        """Open an existing results file to continue a run whose checkpoint holds ``steps``
        steps and ``frames`` frames: anything written after that checkpoint is cut off."""
        h5py = require_h5py()
        f = h5py.File(path, "r+")
        try:
            _load_frame_filter(f, path)
            t = f["tools"]
            for k in ("step_time", "step_force", "step_torque"):
                if t[k].shape[0] < steps:
                    raise OSError(f"{path}: holds {t[k].shape[0]} steps of {k}, the checkpoint needs {steps}")
                t[k].resize(steps, axis=0)
            for k in ("time", "force", "torque"):
                if k in t:
                    del t[k]
            for k, d in f["frames"].items():
                if d.shape[0] < frames:
                    raise OSError(f"{path}: holds {d.shape[0]} frames of {k}, the checkpoint needs {frames}")
                d.resize(frames, axis=0)
            for k in ("final", "metrics"):
                if k in f:
                    del f[k]
            f.attrs["status"] = "running"
            f.attrs["steps_completed"] = steps
            if "metrics_json" in f.attrs:
                del f.attrs["metrics_json"]
            f.flush()
        except BaseException:
            f.close()
            raise
        return cls(path, f)

    # -- writing ---------------------------------------------------------------------------
    @staticmethod
    def _append(d: Any, rows: np.ndarray) -> None:
        n = d.shape[0]
        d.resize(n + len(rows), axis=0)
        d[n:] = rows

    def append_steps(self, time: np.ndarray, force: np.ndarray, torque: np.ndarray) -> None:
        """Append per-step tool data: time (k,) s, force and torque (k, M, 3)."""
        if len(time) == 0:
            return
        t = self._f["tools"]
        self._append(t["step_time"], np.asarray(time, dtype=np.float64))
        self._append(t["step_force"], np.asarray(force, dtype=np.float32))
        self._append(t["step_torque"], np.asarray(torque, dtype=np.float32))
        self._f.attrs["steps_completed"] = t["step_time"].shape[0]

    def append_frame(self, frame: dict[str, Any]) -> None:
        """Append one frame: keys step, time, position, velocity, angular_velocity,
        tool_position, tool_orientation (and bonds_broken when the file has bonds, contact_force
        when it keeps contact forces)."""
        fr = self._f["frames"]
        for k, d in fr.items():
            self._append(d, np.asarray(frame[k])[None])

    def write_means(self, time: np.ndarray, force: np.ndarray, torque: np.ndarray, steps: int) -> None:
        """Write (or replace) the block means: time (s) at the end of each block, shape (T,),
        force (N) and torque (N m), shape (T, M, 3), over blocks of ``steps`` steps."""
        t = self._f["tools"]
        for k, v in (("time", time), ("force", force), ("torque", torque)):
            if k in t:
                del t[k]
            d = t.create_dataset(k, data=np.asarray(v, dtype=np.float64))
            d.attrs["steps_per_sample"] = int(steps)

    def write_final(self, step: int, time: float, arrays: dict[str, np.ndarray], **attrs: int | float) -> None:
        """Write (or replace) ``/final``: the last state's ``arrays`` (position (m), velocity
        (m/s), angular_velocity (rad/s)) at pass step ``step`` and time ``time`` (s), and ``attrs``."""
        if "final" in self._f:
            del self._f["final"]
        g = self._f.create_group("final")
        g.attrs["step"] = int(step)
        g.attrs["time_s"] = float(time)
        for k, v in attrs.items():
            g.attrs[k] = v
        for k, v in arrays.items():
            g.create_dataset(k, data=v, compression="gzip", shuffle=True)

    def write_metrics(self, metrics: dict[str, Any]) -> None:
        """Write (or replace) ``/metrics``, one attribute per metric (NaN for None, text for
        what is not a number), and all of them as the root's ``metrics_json``."""
        if "metrics" in self._f:
            del self._f["metrics"]
        g = self._f.create_group("metrics")
        for k, v in metrics.items():
            if isinstance(v, (int, float, np.integer, np.floating)) or v is None:
                g.attrs[k] = np.nan if v is None else float(v)
            else:
                g.attrs[k] = str(v)
        self._f.attrs["metrics_json"] = _json(metrics)

    def set_status(self, status: str, **attrs: Any) -> None:
        """Set the root's ``status`` ("running", "interrupted", "failed" or "complete") and
        ``attrs``."""
        self._f.attrs["status"] = status
        for k, v in attrs.items():
            self._f.attrs[k] = v

    # -- reading back (for the end of the run) -----------------------------------------------
    def step_series(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The per-step series: time (s), shape (S,), force (N) and torque (N m), shape (S, M, 3)."""
        t = self._f["tools"]
        return t["step_time"][()], t["step_force"][()], t["step_torque"][()]

    def frame0_position(self) -> np.ndarray:
        """Particle positions (m) of frame 0, the start of the pass, shape (N, 3)."""
        return self._f["frames/position"][0]

    @property
    def frame_count(self) -> int:
        """Frames written so far."""
        return int(self._f["frames/step"].shape[0])

    def flush(self) -> None:
        """Write what is buffered to disk."""
        self._f.flush()

    def close(self) -> None:
        """Flush and close the file; closing again does nothing."""
        if self._f is not None and self._f.id.valid:
            self._f.flush()
            self._f.close()
        self._f = None


@dataclass
class PassResults:
    """What a results file holds of a pass, for its metrics: particle positions (N, 3) ``before``
    and ``after`` (m), ``radii`` (m), ``tags``, the block-mean tool forces ``time`` (T,) s and
    ``force`` (T, M, 3) N, the ``tool_names``, the ``primary`` tool, and (broken, total)
    ``bonds`` after the pass when the model has bonds, and each particle's solid ``volumes`` (m^3;
    None in a file written before they were recorded: the spheres' then)."""

    before: np.ndarray
    after: np.ndarray
    radii: np.ndarray
    tags: np.ndarray
    time: np.ndarray
    force: np.ndarray
    tool_names: list[str]
    primary: str
    bonds: tuple[int, int] | None
    volumes: np.ndarray | None = None


def _text(v: Any) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def read_pass(path: str | os.PathLike, before_frame: int = 0, after_frame: int = -1) -> PassResults:
    """The :class:`PassResults` of a results file between two saved frames (default the first
    and the last: the final state when the run completed)."""
    h5py = require_h5py()
    with h5py.File(path, "r") as h5:
        _load_frame_filter(h5, path)
        frames = h5["frames/position"]
        before = np.asarray(frames[before_frame])
        final = after_frame == -1 and "final" in h5
        after = np.asarray(h5["final/position"]) if final else np.asarray(frames[after_frame])
        tools = h5["tools"]
        names = [_text(n) for n in tools.attrs["names"]]
        primary = _text(tools.attrs.get("primary", names[0] if names else ""))
        bonds = None
        if final and "bonds_broken" in h5["final"].attrs:
            bonds = (int(h5["final"].attrs["bonds_broken"]), int(h5["final"].attrs["bonds_total"]))
        elif "bonds_broken" in h5["frames"]:
            d = h5["frames/bonds_broken"]
            bonds = (int(d[after_frame]), int(d.attrs.get("bonds_total", 0)))
        return PassResults(
            before=before, after=after, radii=np.asarray(h5["particles/radius"]), tags=np.asarray(h5["particles/tag"]),
            time=np.asarray(tools["time"]) if "time" in tools else np.zeros(0),
            force=np.asarray(tools["force"]) if "force" in tools else np.zeros((0, len(names), 3)),
            tool_names=names, primary=primary, bonds=bonds,
            volumes=np.asarray(h5["particles/volume"]) if "volume" in h5["particles"] else None)


def block_means(time: np.ndarray, force: np.ndarray, torque: np.ndarray, steps: int, dt: float):
    """Means over consecutive blocks of ``steps`` steps (a last incomplete block is dropped),
    stamped with the time at the end of each block (the state's time after its last step, as
    :class:`warpdem.scenes.PassRecord` does). ``time`` holds the start of each step, ``dt`` (s)
    its length. Forces fluctuate strongly step to step; the mean over a block is what a load
    cell of that bandwidth would read."""
    k = len(time) // steps
    n = k * steps
    m = force.shape[1]
    t = np.asarray(time[:n], dtype=np.float64).reshape(k, steps)[:, -1] + dt
    f = np.asarray(force[:n], dtype=np.float64).reshape(k, steps, m, 3).mean(axis=1)
    q = np.asarray(torque[:n], dtype=np.float64).reshape(k, steps, m, 3).mean(axis=1)
    return t, f, q
