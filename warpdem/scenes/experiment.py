"""The experiment of a scene: soil bin, openers, their motion, time step and analysis inputs.

An experiment is a soil bin (:mod:`warpdem.scenes.soil_bin`) plus one or more openers
(:mod:`warpdem.scenes.openers`) carried by one frame: the openers enter the soil to the working
depth, then travel along +x at constant speed. :func:`load_scene` reads a scene file
(:mod:`warpdem.scenes.config`: schema, ``extends``, presets, overrides, sweeps) and builds its
:class:`Experiment`; :meth:`Experiment.prepare` settles the bed (or loads it from the cache) and
returns a model whose tool motion starts at t = 0; :meth:`Experiment.run_pass` runs the pass in
the loop of :mod:`warpdem.runner` and records tool forces.

Geometry (z up, +x travel): bin floor at z = 0, inside 0..length x 0..width; the nominal bed
surface is z = bin height (the trim level of the top layer's particle centres), the reference of
every depth. ``scale`` multiplies the bin's length and width only (depths, particle sizes,
openers and their offsets are kept); ``particle_scale`` multiplies every particle diameter.
"""
from __future__ import annotations

import copy
import dataclasses
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..analysis import SeedZone
from ..builder import ModelBuilder
from ..errors import ConfigError, check_range
from ..model import Model, MotionSegment, State, rayleigh_time_step
from ..runner import ForceRecorder, LoopRun, Report, run_loop, steps_for, steps_per_interval
from ..solver import Solver, default_skin
from .config import (
    BinSpec,
    OpenerUnitSpec,
    SceneSpec,
    apply_preset_and_overrides,
    read_scene_file,
    scene_spec,
    sweep_cases,
)
from .loaded_bed import FileSoilBin, ParticleSource
from .opener_shapes import opener_mesh, resolve_opener
from .schema import to_dict
from .soil_bin import SettledBed, SoilBin

if TYPE_CHECKING:
    from .openers import Opener

__all__ = [
    "Experiment",
    "PassRecord",
    "Tool",
    "load_scene",
    "load_scene_dict",
    "model_time_step",
]

Log = Callable[[str], None]

DEVICE_BYTES_PER_PARTICLE = 300
"""Device memory (B) of one sphere: every array of the model, state (the contact list with its
history), solver and cell grid, 261-275 B from 1e5 to 1e7 particles in
``benchmarks/bench_soil_bin.py`` (``device_bytes_per_particle``), rounded up."""
BONDED_DEVICE_BYTES_PER_PARTICLE = 500
"""The same with bonds (their rows beside the contact list): about 480 B in the same benchmark."""
HOST_BYTES_PER_PARTICLE = 400
"""Host memory (B) of one sphere while the bed is made: the insertion arrays peak near 190 B
(``tracemalloc`` over ``SoilBin.generate(settle=False)``), and the settling builder and the
settled bed hold copies of them."""
CPU_PARTICLE_STEPS_PER_S = 2.5e6
"""One CPU core's throughput in a soil bin (``benchmarks/bench_soil_bin.py --device cpu``): what
the warning of a long CPU run divides by."""
LONG_RUN_S = 600.0
"""A CPU pass estimated longer than this (s) is announced with its estimate before it starts."""


def host_memory_bytes() -> int | None:
    """Physical memory of this machine (B), ``None`` where the OS does not tell."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return None


def device_memory_bytes(device: str) -> int | None:
    """Memory of ``device`` (B): the host's for the CPU, the card's for a CUDA device."""
    if str(device).startswith("cpu"):
        return host_memory_bytes()
    import warp as wp

    total = getattr(wp.get_device(device), "total_memory", 0)
    return int(total) if total else None


def _gb(n_bytes: float) -> str:
    return f"{n_bytes / 1e9:.3g} GB"


def _duration(seconds: float) -> str:
    return f"{seconds / 60:.3g} min" if seconds < 7200 else f"{seconds / 3600:.3g} h"

def model_time_step(run: Any, dt: float, solver: Solver) -> float:
    """The pass's time step (s) once its model is built: the scene's ``run.time_step_s``,
    checked against the solver's limits (:class:`ConfigError` naming the key), or else
    ``run.time_step_fraction`` of the model's Rayleigh step, which is shortened where
    multi-sphere bodies touch (:attr:`Model.rayleigh_time_step`), within the solver's limit.
    ``dt`` is the step the scene's nominal Rayleigh step gives (its smallest sphere): for free
    spheres the model's is no shorter, so their step is ``dt`` to the bit."""
    if run.time_step_s is not None:
        try:
            solver.check_time_step(dt)
        except ConfigError as exc:
            raise ConfigError(f"run.time_step_s = {dt!r} s: {exc}") from None
        return dt
    # the fraction means the same omega dt for bodies as for spheres; the solver's limit
    # (max_rayleigh_fraction) alone would let bodies run at 0.4 of their step whatever the fraction
    return min(dt, run.time_step_fraction * solver.model.rayleigh_time_step, solver.max_time_step)


# --------------------------------------------------------------------------------------------
# placed openers and the record of a pass
# --------------------------------------------------------------------------------------------


def _extent_below(vertices: np.ndarray, indices: np.ndarray, z_cut: float) -> tuple[float, float]:
    """The x range (m) of the part of a mesh at or below ``z_cut``: vertices below it and the points
    where triangle edges cross it."""
    v = np.asarray(vertices, dtype=np.float64)
    tri = np.asarray(indices).reshape(-1, 3)
    xs = [v[v[:, 2] <= z_cut, 0]]
    for a, b in ((0, 1), (1, 2), (2, 0)):
        p, q = v[tri[:, a]], v[tri[:, b]]
        cross = (p[:, 2] - z_cut) * (q[:, 2] - z_cut) < 0.0
        t = (z_cut - p[cross, 2]) / (q[cross, 2] - p[cross, 2])
        xs.append(p[cross, 0] + t * (q[cross, 0] - p[cross, 0]))
    x = np.concatenate(xs)
    return float(x.min()), float(x.max())


@dataclass
class Tool:
    """One placed opener: mesh (mesh frame, tip at the origin), where its tip starts at t = 0
    (m) and how it moves; ``width_m`` its lateral extent, ``y_m`` its centreline,
    ``submerged_length_m`` the x extent of the part below the surface at working depth."""

    name: str
    type: str
    material: str
    shape: dict
    vertices: np.ndarray
    indices: np.ndarray
    start: tuple[float, float, float]
    motion: list[MotionSegment]
    y_m: float
    y_extent_m: tuple[float, float]
    height_m: float
    submerged_length_m: float

    @property
    def width_m(self) -> float:
        """Lateral extent of the tool (m)."""
        return self.y_extent_m[1] - self.y_extent_m[0]

    def describe(self) -> dict:
        """JSON-able record of the placed tool (for run records)."""
        return {"name": self.name, "type": self.type, "material": self.material, "shape": self.shape,
                "tip_start_m": list(self.start), "y_m": self.y_m, "width_m": self.width_m,
                "height_m": self.height_m, "submerged_length_m": self.submerged_length_m,
                "motion": [dataclasses.asdict(s) for s in self.motion]}


@dataclass
class PassRecord:
    """Tool forces of a pass: ``time`` (s, end of each record interval), ``force`` and
    ``torque`` (N, N m; shape (samples, tools, 3)), each the mean over the interval of the force
    the soil exerts on the tool. Draught (N) is -F_x (travel +x)."""

    time: np.ndarray
    force: np.ndarray
    torque: np.ndarray
    tool_names: list[str]
    wall_time_s: float
    steps: int

    @property
    def draught(self) -> np.ndarray:
        """(samples, tools), N."""
        return -self.force[:, :, 0]


# --------------------------------------------------------------------------------------------
# the experiment
# --------------------------------------------------------------------------------------------


class Experiment:
    """A validated scene: soil bin, openers, their motion, time step and analysis inputs.

    Attributes: ``name``, ``config`` (the fully resolved config, JSON-able;
    ``load_scene_dict(exp.config)`` rebuilds it), ``spec`` (the dataclass tree), ``soil_bin``
    (:class:`~warpdem.scenes.soil_bin.SoilBin` at the scene's scale), ``tools``
    (:class:`Tool`), ``tool_names``, ``dt`` (s; :meth:`prepare` may shorten it to the model's
    critical time step), ``duration`` (s), ``entry_time`` (s), ``record_interval_s`` (s, the
    interval of a tool-force sample: ``run.record_interval_s``), ``surface_z`` (m), ``bed``
    (the :class:`SettledBed` once prepared), ``steady_starts`` (s, when each opener is steady;
    ``steady_start`` the first's), ``x_range`` (m, the furrow section every opener cut steadily
    and left behind by the end of the pass: where the furrows are measured).
    """

    builder_name = "scene"
    """How ``warpdem resume`` rebuilds it: :func:`load_scene_dict` (``warpdem.run.EXPERIMENT_BUILDERS``)."""

    def __init__(self, spec: SceneSpec, source: str = "<dict>", base_dir: Path | None = None) -> None:
        self.spec = spec
        self.source = source
        self.name = spec.name
        s = spec
        materials = {n: m.material(n) for n, m in s.materials.items()}
        conventions = s.contact_conventions
        interactions = {tuple(sorted(it.materials)): it.interaction(conventions) for it in s.interactions}
        layers = [dataclasses.replace(layer, material=layer.material or s.soil_material,
                                      size=layer.size.scaled(s.particle_scale)) for layer in s.layers]
        bin_kw = dict(
            length_m=s.bin.length_m * s.scale, width_m=s.bin.width_m * s.scale, height_m=s.bin.height_m,
            layers=layers, materials=materials, interactions=interactions, wall_material=s.bin.wall_material,
            settle=s.settle, seed=s.seed, gravity=tuple(s.gravity_m_per_s2),
            restitution_model=conventions.restitution_model,
        )
        source = None if s.bin.initial_particles is None else particle_source(s.bin, base_dir)
        self.soil_bin = SoilBin(**bin_kw) if source is None else FileSoilBin(**bin_kw, source=source)
        for m in self.soil_bin.used_materials([s.opener.material]):
            for soil in self.soil_bin.soil_materials:
                self.soil_bin.interaction(soil, m)  # every pair that can touch must be defined
        self.surface_z = s.bin.height_m
        self.d_max = max(layer.size.bounds[1] for layer in layers)
        # bonds form between listed partners only: the gap must stay within the default skin
        # (checked here, before settling; cohesion can only lengthen that skin)
        skin = default_skin(0.5 * min(layer.size.bounds[0] for layer in layers))
        if s.bonding.enabled and s.bonding.gap_m > skin:
            raise ConfigError(f"bonding.gap_m = {s.bonding.gap_m!r} m: must be at most the contact skin, half the "
                              f"smallest particle radius = {skin:.4g} m")
        # typical diameter of the top layer (mid-range): the lateral bin of the furrow profile
        self.d_top = float(np.mean(min(layers, key=lambda la: la.depth_range_m[0]).size.bounds))
        self.rayleigh_time_step = min(
            rayleigh_time_step(0.5 * layer.size.bounds[0], materials[layer.material].density,
                               materials[layer.material].shear_modulus, materials[layer.material].poisson_ratio)
            for layer in layers)
        if s.run.time_step_s is not None:
            limit = 0.4 * self.rayleigh_time_step
            check_range("run.time_step_s", s.run.time_step_s, 0.0, limit, low_inclusive=False, unit="s")
            self.dt = s.run.time_step_s
        else:
            self.dt = s.run.time_step_fraction * self.rayleigh_time_step
        self.record_interval_s = float(s.run.record_interval_s)
        self.critical_time_step = math.inf  # the model's, once prepared: dt may then be shortened to its limit
        carrier = resolve_opener(s.opener.type, s.opener.shape, "opener.shape", base_dir)
        self.config = to_dict(s)
        if source is not None:  # absolute: resume reads the same file wherever it runs
            self.config["bin"]["initial_particles"] = str(source.path)
        self.config["opener"]["shape"] = to_dict(carrier)
        self._plan_tools(carrier, base_dir)
        self.tool_names = [t.name for t in self.tools]
        self.bed: SettledBed | None = None

    # -- tools and motion --------------------------------------------------------------------
    def _plan_tools(self, carrier: Opener, base_dir: Path | None) -> None:
        s, o = self.spec, self.spec.opener
        length, width, depth = self.soil_bin.length_m, self.soil_bin.width_m, o.depth_m
        floor_gap = self.d_max
        if not depth < s.bin.height_m - floor_gap:
            raise ConfigError(f"opener.depth_m = {depth!r} m: deeper than the bin allows; must be in "
                              f"(0, {s.bin.height_m - floor_gap:g}) m (bin.height_m = {s.bin.height_m:g} m less one "
                              f"particle diameter above the floor)")
        units = s.openers or [OpenerUnitSpec(name=o.type)]
        self.entry_time = 0.0 if o.entry == "horizontal" else (o.start_clearance_m + depth) / o.entry_speed_m_per_s
        z_start = self.surface_z - depth if o.entry == "horizontal" else self.surface_z + o.start_clearance_m
        x_front0 = o.start_x_m + max(u.longitudinal_offset_m for u in units)
        travel_start = self.entry_time if o.entry == "vertical" else 0.0
        x_stop = length - o.stop_before_wall_m
        x_front_at_depth = x_front0 + (0.0 if o.entry == "vertical" else o.speed_m_per_s * self.entry_time)
        if not x_stop > x_front_at_depth:
            raise ConfigError(
                f"opener.stop_before_wall_m = {o.stop_before_wall_m!r} m: the front-most tip reaches working depth "
                f"at x = {x_front_at_depth:.4g} m and would have to stop at x = {x_stop:.4g} m (bin length "
                f"{length:.4g} m at scale {s.scale:g}); must be < {length - x_front_at_depth:.4g} m, or lengthen "
                f"bin.length_m / scale, or lower opener.start_x_m")
        self.duration = travel_start + (x_stop - x_front0) / o.speed_m_per_s
        self.travel_start = travel_start
        motion = {
            "inclined": [MotionSegment(0.0, (o.speed_m_per_s, 0.0, -o.entry_speed_m_per_s)),
                         MotionSegment(self.entry_time, (o.speed_m_per_s, 0.0, 0.0))],
            "vertical": [MotionSegment(0.0, (0.0, 0.0, -o.entry_speed_m_per_s)),
                         MotionSegment(self.entry_time, (o.speed_m_per_s, 0.0, 0.0))],
            "horizontal": [MotionSegment(0.0, (o.speed_m_per_s, 0.0, 0.0))],
        }[o.entry] + [MotionSegment(self.duration)]  # the carrier stops at the end of the pass
        self.tools: list[Tool] = []
        for i, u in enumerate(units):
            ukey = f"openers.{i}" if s.openers else "opener"
            kind = u.type or o.type
            if s.openers and (u.shape or u.type):
                merged = {**(s.opener.shape if kind == o.type else {}), **u.shape}
                opener = resolve_opener(kind, merged, f"{ukey}.shape", base_dir)
                # the resolved shape (paths made absolute): resume rebuilds the same opener wherever it runs
                self.config["openers"][i]["shape"] = to_dict(opener)
            else:
                opener = carrier
            shape = to_dict(opener)
            shape_key = f"{ukey}.shape" if s.openers and (u.shape or u.type) else "opener.shape"
            try:
                verts, idx = opener_mesh(opener)
            except RuntimeError as exc:  # dimensions each in range whose combination folds the mesh
                msg = f"{shape_key} = {shape!r}: these dimensions give no closed opener mesh ({exc})"
                raise ConfigError(msg) from None
            y_ref = 0.0 if u.y_reference == "wall" else 0.5 * width
            y = y_ref + u.lateral_offset_m
            y_lo, y_hi = float(verts[:, 1].min()), float(verts[:, 1].max())
            lo_ok, hi_ok = -y_lo - y_ref, width - y_hi - y_ref
            if y_hi - y_lo > width + 1e-9:  # no lateral offset fits: the shape is what to change
                raise ConfigError(
                    f"{shape_key}: the opener is {y_hi - y_lo:.4g} m wide, wider than the bin ({width:.4g} m wide "
                    f"at scale {s.scale:g}): narrow the opener or widen bin.width_m / scale")
            if not (y + y_lo >= -1e-9 and y + y_hi <= width + 1e-9):
                raise ConfigError(
                    f"{ukey}.lateral_offset_m = {u.lateral_offset_m!r} m: the opener ({y_hi - y_lo:.4g} m wide) "
                    f"would stick out of the bin ({width:.4g} m wide at scale {s.scale:g}); must be in "
                    f"[{lo_ok:.4g}, {hi_ok:.4g}] m from the "
                    f"{'y = 0 wall' if u.y_reference == 'wall' else 'centreline'}")
            height = float(verts[:, 2].max())
            if not height > depth + o.start_clearance_m:
                raise ConfigError(f"{ukey}.shape: the opener is {height:.4g} m tall, not taller than opener.depth_m + "
                                  f"opener.start_clearance_m = {depth + o.start_clearance_m:.4g} m")
            x_lo, x_hi = _extent_below(verts, idx, depth)
            self.tools.append(Tool(
                name=u.name, type=kind, material=o.material, shape=shape, vertices=verts, indices=idx,
                start=(o.start_x_m + u.longitudinal_offset_m, y, z_start), motion=motion, y_m=y,
                y_extent_m=(y + y_lo, y + y_hi), height_m=height, submerged_length_m=x_hi - x_lo,
            ))
        # steady state of each opener: tip at depth inside the bin, then the whole submerged body
        # in the soil plus one depth of travel for the soil wedge ahead
        v = o.speed_m_per_s
        self.steady_starts: list[float] = []
        for t in self.tools:
            t_in = self.entry_time if o.entry != "horizontal" else max(0.0, -t.start[0] / v)
            self.steady_starts.append(t_in + (t.submerged_length_m + depth) / v)
        late = max(range(len(self.tools)), key=lambda j: self.steady_starts[j])
        if not self.steady_starts[late] < self.duration:
            raise ConfigError(
                f"bin.length_m = {s.bin.length_m!r} m: at scale {s.scale:g} the pass ({self.duration:.3g} s) ends "
                f"before opener {self.tools[late].name!r} is steady ({self.steady_starts[late]:.3g} s): lengthen the "
                f"bin, raise scale or lower opener.start_x_m")
        steady_s = self.duration - self.steady_starts[late]
        if not 10 * s.run.record_interval_s < steady_s:  # the steady force statistics need ten samples at least
            raise ConfigError(
                f"run.record_interval_s = {s.run.record_interval_s!r} s: the steady part of the pass "
                f"({steady_s:.3g} s, opener {self.tools[late].name!r}) holds fewer than 10 force samples; must be "
                f"< {steady_s / 10:.3g} s, or lengthen the bin")
        self.steady_start = self.steady_starts[0]  # the first (primary) opener's

        def x_at(t: Tool, time_s: float) -> float:  # tip x at a time
            return t.start[0] + v * max(0.0, time_s - self.travel_start)

        # the furrow section every opener cut in steady state and has left behind by the end of the
        # pass: no furrow is measured where an opener (e.g. a rear row in the front row's furrow,
        # or beside it) still stands or had not yet settled to its steady cut
        x0 = max(x_at(t, ts) for t, ts in zip(self.tools, self.steady_starts))
        x1 = min(x_at(t, self.duration) - t.submerged_length_m - 0.5 * depth for t in self.tools)
        self.x_range = (x0, x1)
        if not self.x_range[1] > self.x_range[0]:
            raise ConfigError(
                f"bin.length_m = {s.bin.length_m!r} m: too short at scale {s.scale:g} for a steady furrow section "
                f"behind every opener (steady from x = {x0:.4g} m, left behind up to x = {x1:.4g} m): lengthen the "
                f"bin, raise scale or bring the rows closer along travel")

    # -- build -------------------------------------------------------------------------------
    def estimated_particles(self) -> int:
        """Spheres the bed will hold, estimated from the scene before inserting any: each
        deposit's volume x its packing (``settle.packing_estimate`` or the compaction's target
        density) / the mean particle volume, with ``settle.overfill``, times the spheres of a body."""
        sb = self.soil_bin
        area = sb.length_m * sb.width_m
        total = 0
        for group in sb.deposits():
            bottom, top = sb.layers[group[0]], sb.layers[group[-1]]
            volume = area * (bottom.depth_range_m[1] - top.depth_range_m[0])
            bodies = sb._layer_count(bottom, volume) * (1.0 + sb.settle.overfill)
            total += math.ceil(bodies) * bottom.shape.components
        return total

    def check_resources(self, device: str = "cpu", log: Log | None = None) -> int:
        """Refuse (:class:`ConfigError` with the estimate) a bed whose memory exceeds the device's,
        and log a warning with the estimated time of a long CPU pass; returns the estimated
        sphere count (:meth:`estimated_particles`). The host arrays of insertion count on the
        CPU's memory too; a CUDA device holds only the model, state and solver."""
        n = self.estimated_particles()
        per = BONDED_DEVICE_BYTES_PER_PARTICLE if self.spec.bonding.enabled else DEVICE_BYTES_PER_PARTICLE
        on_cpu = str(device).startswith("cpu")
        fix = "coarsen the particles (particle_scale, layers.N.size) or shrink the bin (scale, bin.*, layers)"
        need_host = n * HOST_BYTES_PER_PARTICLE + (n * per if on_cpu else 0)
        host = host_memory_bytes()
        if host is not None and need_host > host:
            raise ConfigError(
                f"the bed would hold about {n:.3g} particles, needing about {_gb(need_host)} of host memory "
                f"({HOST_BYTES_PER_PARTICLE + (per if on_cpu else 0)} B each); this machine has {_gb(host)}: {fix}")
        if not on_cpu:
            mem = device_memory_bytes(device)
            if mem is not None and n * per > mem:
                raise ConfigError(
                    f"the bed would hold about {n:.3g} particles, needing about {_gb(n * per)} on {device} "
                    f"({per} B each); it has {_gb(mem)}: {fix}")
        if on_cpu:
            pass_s = n * self.steps / CPU_PARTICLE_STEPS_PER_S
            if pass_s > LONG_RUN_S:
                (log or (lambda _m: None))(
                    f"{self.name}: warning: about {n:.3g} particles x {self.steps} steps: the pass alone will take "
                    f"about {_duration(pass_s)} on the CPU (one core, {CPU_PARTICLE_STEPS_PER_S:.2g} "
                    f"particle-steps/s), settling the bed comes on top; a CUDA device or the smaller presets "
                    f"run faster")
        return n

    def pass_builder(self, device: str = "cpu", cache_dir: str | os.PathLike | None = None, log: Log | None = None,
                     *, settle: bool = True) -> ModelBuilder:
        """Settle the bed (or load it from the cache, see :meth:`SoilBin.generate`; kept as
        :attr:`bed`) and return the builder of the pass model: the settled particles at rest,
        walls, openers with motion from t = 0 and, where ``bonding.enabled``, the bonds'
        parameters. :meth:`prepare` finalizes it; :func:`warpdem.run.run_worlds` packs several
        as worlds of one model."""
        log = log or (lambda _m: None)
        self.check_resources(device, log)
        self.bed = self.soil_bin.generate(device, cache_dir=cache_dir, log=log, settle=settle)
        b = self.soil_bin.builder(self.bed, extra_materials=[self.spec.opener.material])
        # the scene's interactions carry its conventions explicitly (the bed settled under them
        # too); the pairs the scene leaves unset (wall and tool, which never touch) take them here
        b.conventions = self.spec.contact_conventions
        for t in self.tools:
            b.add_mesh(t.vertices, t.indices, t.material, position=t.start, motion=t.motion, name=t.name)
        bonding = self.spec.bonding
        if bonding.enabled:
            soil = self.soil_bin.soil_materials
            own = {tuple(sorted(it.materials)): it.bond_parameters for it in self.spec.interactions}
            for i, a in enumerate(soil):
                for c in soil[i:]:
                    it = self.soil_bin.interaction(a, c)
                    bond = bonding.parameters(own.get(tuple(sorted((a, c)))))
                    b.set_interaction(a, c, dataclasses.replace(it, params={**it.params, **bond}))
        for r in self.bed.report:
            log(f"{self.name}: layer '{r.name}' (tag {r.tag}, {r.depth_range_m[0]:g}-{r.depth_range_m[1]:g} m): "
                f"{r.particle_count} particles, bulk density {r.bulk_density_kg_per_m3:.4g} kg/m^3, "
                f"porosity {r.porosity:.3f}")
        return b

    def pass_solver(self, model: Model) -> Solver:
        """The pass's solver of ``model`` (the finalized :meth:`pass_builder`); sets :attr:`dt`
        to the model's time step (:func:`model_time_step`)."""
        solver = Solver(model, gather_pairs=self.spec.run.pair_forces == "gather")
        self.critical_time_step = model.critical_time_step
        self.dt = model_time_step(self.spec.run, self.dt, solver)
        return solver

    def prepare(self, device: str = "cpu", cache_dir: str | os.PathLike | None = None, log: Log | None = None,
                *, settle: bool = True) -> tuple[Model, State, Solver]:
        """Settle the bed (or load it from the cache, see :meth:`SoilBin.generate`), then return
        the pass model (settled particles at rest, walls, openers with motion from t = 0), a
        fresh state at t = 0 that starts from the contacts the bed settled with (their
        tangential springs hold it at rest; bonded where ``bonding.enabled``) and a solver. ``settle=False``
        skips settling (loose columns; for checking that a scene builds). Deterministic for a
        given config."""
        log = log or (lambda _m: None)
        t0 = time.perf_counter()
        model = self.pass_builder(device, cache_dir, log, settle=settle).finalize(device)
        state, solver = model.state(), self.pass_solver(model)
        state.load_contacts(*self.bed.contacts.for_model(self.bed.count))  # at rest as settled, springs and all
        if self.spec.bonding.enabled:
            bonds = solver.form_bonds(state, gap=self.spec.bonding.gap_m)
            log(f"{self.name}: {bonds} bonds between soil particles closer than {self.spec.bonding.gap_m:g} m")
        log(f"{self.name}: {model.particle_count} particles, {len(self.tools)} opener(s), dt {self.dt:.3g} s, "
            f"{self.steps} steps for {self.duration:.3g} s (prepared in {time.perf_counter() - t0:.1f} s)")
        return model, state, solver

    @property
    def steps(self) -> int:
        """Steps of the pass (:func:`~warpdem.runner.steps_for` its duration)."""
        return steps_for(self.duration, self.dt)

    def run_pass(self, model: Model, state: State, solver: Any, log: Log | None = None,
                 record_interval_s: float | None = None, end_time: float | None = None) -> PassRecord:
        """Run the pass to ``end_time`` (default :attr:`duration`), recording the mean tool
        force and torque over each ``record_interval_s`` (default ``run.record_interval_s``)."""
        log = log or (lambda _m: None)
        every = steps_per_interval(record_interval_s or self.record_interval_s, self.dt)
        remaining = (end_time or self.duration) - state.time
        steps = steps_for(remaining, self.dt) if remaining > 0 else 0
        forces = ForceRecorder(model, every)

        def say(run: LoopRun) -> None:
            log(f"{self.name}: t = {run.state.time:.3f} s, step {run.step}/{steps}, draught "
                f"{-forces.force[-1][0][0] if forces.force else 0.0:.3g} N")

        t0 = time.perf_counter()
        run_loop(solver, state, self.dt, [forces, Report(steps, say)], steps=steps)
        wall = time.perf_counter() - t0
        t, f, m = forces.arrays()
        return PassRecord(time=t, force=f, torque=m, tool_names=list(self.tool_names), wall_time_s=wall, steps=steps)

    # -- analysis and records ----------------------------------------------------------------
    def _analysis_window(self, tool: Tool) -> tuple[np.ndarray, tuple[float, float]]:
        """The lateral window (bin edges, m) of ``tool``'s furrow and the bounds (m) it may grow to."""
        a, depth = self.spec.analysis, self.spec.opener.depth_m
        half = a.half_width_m or (0.5 * tool.width_m + 2.5 * depth)
        # openers laterally clear of this one cut furrows of their own: stop half-way to the nearest
        others = [abs(t.y_m - tool.y_m) for t in self.tools if abs(t.y_m - tool.y_m) > 0.5 * tool.width_m]
        reach = 0.5 * min(others) if others else math.inf
        half = min(half, reach)
        lo_wall, hi_wall = self.d_max, self.soil_bin.width_m - self.d_max
        y_lo, y_hi = max(tool.y_m - half, lo_wall), min(tool.y_m + half, hi_wall)
        bw = a.bin_width_m or self.d_top
        n = max(2, int(round((y_hi - y_lo) / bw)))
        # the window may grow on each side half-way to the nearest furrow on that side, or to the wall
        below = [tool.y_m - t.y_m for t in self.tools if tool.y_m - t.y_m > 0.5 * tool.width_m]
        above = [t.y_m - tool.y_m for t in self.tools if t.y_m - tool.y_m > 0.5 * tool.width_m]
        bounds = (max(tool.y_m - 0.5 * min(below, default=math.inf), lo_wall),
                  min(tool.y_m + 0.5 * min(above, default=math.inf), hi_wall))
        return np.linspace(y_lo, y_hi, n + 1), bounds

    def _tool_parameters(self, j: int) -> dict:
        """The keywords of :func:`~warpdem.analysis.compute_all` that belong to tool ``j``."""
        a, tool = self.spec.analysis, self.tools[j]
        y_edges, y_bounds = self._analysis_window(tool)
        out = {
            "y_edges": y_edges,
            "y_bounds": (float(y_bounds[0]), float(y_bounds[1])),
            "opener_width": float(tool.width_m),
            "y_center": float(tool.y_m),
            "force_window": (float(self.steady_starts[j]), float(self.duration)),
        }
        if a.seed_zone is not None:
            z = a.seed_zone
            out["seed_zone"] = SeedZone(y_min=tool.y_m - z.half_width_m, y_max=tool.y_m + z.half_width_m,
                                        z_min=self.surface_z - z.depth_bottom_m, z_max=self.surface_z - z.depth_top_m,
                                        x_min=self.x_range[0], x_max=self.x_range[1])
        return out

    def analysis_parameters(self) -> dict:
        """Keyword arguments of :func:`warpdem.analysis.compute_all` besides the particle arrays,
        for the first opener's furrow: ``y_edges`` (m: its lateral window, centred on it, half
        ``analysis.half_width_m`` or its half width + 2.5 depths wide, at most half-way to the
        nearest opener beside it and one particle diameter from the walls), ``y_bounds`` (m: how
        far the window may grow where a ridge or furrow reaches its edge: half-way to the
        neighbours, the walls), ``x_range`` (m, the steady furrow section every opener has cut
        and left), ``surface_z`` (m, the nominal surface: the trim level of the top layer),
        ``opener_width``, ``row_spacing`` (if the paper gives one), ``y_center``, ``cell_width``,
        ``seed_zone`` (if configured), ``force_window`` (s, the opener's steady travel). With
        several openers, ``openers`` maps each opener's name to its own ``y_edges``,
        ``y_bounds``, ``opener_width``, ``y_center``, ``force_window`` and ``seed_zone``
        (:func:`~warpdem.analysis.pass_metrics` gives their metrics prefixed by the name)."""
        a = self.spec.analysis
        out = {
            **self._tool_parameters(0),
            "x_range": tuple(float(x) for x in self.x_range),
            "surface_z": float(self.surface_z),
            "cell_width": float(a.cell_width_m or 2.0 * self.d_max),
        }
        if a.row_spacing_m is not None:
            out["row_spacing"] = float(a.row_spacing_m)
        if len(self.tools) > 1:
            out["openers"] = {t.name: self._tool_parameters(j) for j, t in enumerate(self.tools)}
        return out

    def describe(self) -> dict:
        """JSON-able record: the resolved config plus what follows from it (and, once prepared,
        the bed: particle count and achieved bulk density and porosity per layer)."""
        b = self.soil_bin
        out = {
            "scene": self.name,
            "source": self.source,
            "config": copy.deepcopy(self.config),
            "bin_m": {"length": b.length_m, "width": b.width_m, "height": b.height_m},
            "dt_s": self.dt,
            "rayleigh_time_step_s": self.rayleigh_time_step,
            "dt_rayleigh_fraction": self.dt / self.rayleigh_time_step,
            # set once prepared: 2/omega of the stiffest resting contact (null: none has a spring at rest)
            "critical_time_step_s": None if math.isinf(self.critical_time_step) else self.critical_time_step,
            "duration_s": self.duration,
            "entry_time_s": self.entry_time,
            "steps": self.steps,
            "force_window_s": [self.steady_start, self.duration],
            "force_windows_s": {t.name: [ts, self.duration] for t, ts in zip(self.tools, self.steady_starts)},
            "furrow_x_range_m": list(self.x_range),
            "surface_z_m": self.surface_z,
            "tools": [t.describe() for t in self.tools],
            "settling_damping_during_pass": False,
            "bed_cache_key": b.cache_key(),
        }
        if self.bed is not None:
            out["bed"] = {
                "particle_count": self.bed.count,
                "settled_contacts": len(self.bed.contacts.particle),  # the pass starts from them
                "layers": [dataclasses.asdict(r) for r in self.bed.report],
                "settle": self.bed.info,
            }
        return out

    # -- sweeps ------------------------------------------------------------------------------
    def cases(self) -> list[Experiment]:
        """The experiments of the ``[sweep]`` (just ``[self]`` without one), each with a
        ``case`` label and name ``<name>__<label>``; all share this config otherwise
        (:func:`~warpdem.scenes.config.sweep_cases`)."""
        if self.spec.sweep is None:
            return [self]
        return [_build(cfg, f"{self.source} [sweep case {label}]", None)
                for label, cfg in sweep_cases(self.config, self.spec.sweep)]


# --------------------------------------------------------------------------------------------
# loading
# --------------------------------------------------------------------------------------------


def particle_source(spec: BinSpec, base_dir: Path | None) -> ParticleSource:
    """The :class:`~warpdem.scenes.loaded_bed.ParticleSource` of ``bin.initial_particles``: the
    path resolved against ``base_dir`` (the scene file's folder; None: the working folder), the
    format from the key or the file's extension; :class:`ConfigError` when the file is missing."""
    from ..io.beds import bed_format

    path = Path(spec.initial_particles).expanduser()
    if not path.is_absolute():
        path = (base_dir or Path.cwd()) / path
    path = path.resolve()
    if not path.is_file():
        raise ConfigError(f"bin.initial_particles = {spec.initial_particles!r}: bed file not found ({path})")
    try:
        fmt = bed_format(path, spec.initial_particles_format)
    except ConfigError as exc:
        raise ConfigError(f"bin.initial_particles_format: {exc}") from None
    if fmt in ("csv", "results-h5") and spec.initial_particles_units != "m":
        raise ConfigError(f"bin.initial_particles_units = {spec.initial_particles_units!r}: a {fmt} bed is in metres "
                          f"by its own layout; the units apply to LIGGGHTS dumps and EDEM files")
    types = {k: (t.tag, t.material) for k, t in spec.initial_particles_types.items()}
    return ParticleSource(path=path, format=fmt, units=spec.initial_particles_units,
                          offset_m=tuple(spec.initial_particles_offset_m),
                          rotation_deg=spec.initial_particles_rotation_deg, types=types, settle=spec.settle_loaded,
                          frame=spec.initial_particles_frame)


def _build(data: dict, source: str, base_dir: Path | None) -> Experiment:
    spec = scene_spec(data, source)
    try:
        return Experiment(spec, source, base_dir)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def _resolve(data: dict, source: str, base_dir: Path | None, overrides: Sequence[str]) -> Experiment:
    exp = _build(apply_preset_and_overrides(data, source, overrides), source, base_dir)
    if exp.spec.sweep is not None:
        exp.cases()  # every case must validate too: a bad level fails at load, naming its key
    return exp


def load_scene(path: str | os.PathLike, overrides: Sequence[str] = ()) -> Experiment:
    """Read and validate a scene file (TOML); ``overrides`` are ``"dotted.key=value"`` strings
    applied (after ``preset``) before validation. Raises :class:`ConfigError`."""
    p = Path(path)
    return _resolve(read_scene_file(p), str(p), p.parent, overrides)


def load_scene_dict(config: dict, source: str = "<dict>") -> Experiment:
    """:func:`load_scene` from an already parsed table (e.g. ``exp.config``, to resume)."""
    if not isinstance(config, dict):
        raise ConfigError(f"{source}: a scene must be a table, got {type(config).__name__}")
    return _resolve(config, source, None, ())


