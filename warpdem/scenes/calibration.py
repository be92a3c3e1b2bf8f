"""Calibration experiments as scenes: the angle-of-repose tests the papers calibrate their soil on.

A scene file says which experiment it is with a top-level ``experiment`` key (absent: the
soil-bin tool pass of :mod:`warpdem.scenes.experiment`):

* ``repose_cylinder`` -- seed 001's lifting-cylinder test: a pipe standing on a plate is filled
  with the soil particles, then raised at constant speed; the particles run out and leave a heap
  on the plate (``[cylinder]``).
* ``stacking_hopper`` -- seed 002's stacking-angle test: a conical hopper, its outlet closed by a
  gate, is filled; the gate slides away and the particles fall onto the plate below and stack
  (``[hopper]``).

Both fill their container the same way (``[fill]``): ``particle_count`` particles on a loose
cubic lattice (``spacing`` x the largest diameter apart, randomly shifted within the free space,
which keeps them apart) inside the container, from its bottom up, continued above its rim at the
rim's radius if the container is full; they fall and settle under gravity from t = 0 to
``settle_time_s``, the container closed, and the test starts then. The plate is the plane z = 0
of ``plate_material``; the container's axis is the z axis. The run ends a fixed time later
(``rest_time_s`` after the pipe stops, ``discharge_time_s`` after the gate opens): the heap
is then measured by :func:`warpdem.analysis.repose.repose_angle` on the particles below the
container (metrics.json ``repose_angle_deg``, ``repose_angle_std_deg`` and the fit's details,
``heap_particle_fraction``: the fraction of the particles in the heap).

The schema (:class:`CalibrationSpec`) reuses the scene file's material, interaction, size and
run tables (:mod:`warpdem.scenes.config`); presets and overrides work as for every scene file;
a calibration file has no ``[sweep]``. :func:`load_calibration` reads a file,
:func:`load_calibration_dict` rebuilds an experiment from its ``config`` (what ``warpdem resume``
calls through the builder :data:`BUILDER_NAME`).
"""
from __future__ import annotations

import copy
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..analysis.repose import repose_angle
from ..builder import ModelBuilder
from ..errors import ConfigError, check_range
from ..model import Model, MotionSegment, State, rayleigh_time_step
from ..params import DIMENSIONLESS
from ..runner import steps_for
from ..solver import Solver
from .config import (
    EXPERIMENT_KEY,
    ConventionsSpec,
    InteractionSpec,
    MaterialSpec,
    RunSpec,
    apply_preset_and_overrides,
    check_interactions,
    read_scene_file,
)
from .experiment import Experiment, load_scene, model_time_step
from .schema import REQUIRED, from_dict, join, schema_table, setting, to_dict
from .soil_bin import SizeDistribution, _box_mesh

__all__ = [
    "BUILDER_NAME",
    "CALIBRATION_EXPERIMENTS",
    "CalibrationExperiment",
    "CalibrationSpec",
    "CylinderSpec",
    "FillSpec",
    "HopperSpec",
    "ReposeAnalysisSpec",
    "is_calibration",
    "keys_markdown",
    "load_any_scene",
    "load_calibration",
    "load_calibration_dict",
    "revolved_shell",
]

CALIBRATION_EXPERIMENTS = ("repose_cylinder", "stacking_hopper")
"""The values of a scene file's ``experiment`` key this module builds."""

BUILDER_NAME = "calibration"
"""How ``warpdem resume`` rebuilds a calibration run (``warpdem.run.EXPERIMENT_BUILDERS``)."""

Log = Callable[[str], None]

_CLEARANCE = 1.05
"""Fill particles start this many radii (of the largest particle) clear of every wall."""


# --------------------------------------------------------------------------------------------
# schema
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class FillSpec:
    """The particles the container is filled with and how long they settle before the test."""

    particle_count: int = setting(REQUIRED, unit=DIMENSIONLESS, low=1, high=100_000_000,
                                  doc="particles filled into the container")
    size: SizeDistribution = setting(REQUIRED)
    material: str | None = setting(None, doc="material of the particles (unset: the scene's soil_material)")
    spacing: float = setting(1.2, unit=DIMENSIONLESS, low=1.0, high=3.0, low_open=True,
                             doc="loose lattice spacing of the fill / largest particle diameter")
    settle_time_s: float = setting(0.5, unit="s", low=0.0, low_open=True,
                                   doc="the fill falls and settles in the closed container until then; the test "
                                       "starts at this time")


@dataclass(frozen=True, kw_only=True)
class CylinderSpec:
    """The lifting cylinder: a pipe standing on the plate, raised at ``lift_speed_m_per_s`` by
    ``lift_height_m`` (default: until its rim has passed the top of the loose fill), then held;
    the run ends ``rest_time_s`` later."""

    inner_radius_m: float = setting(REQUIRED, unit="m", low=0.0, high=5.0, low_open=True, doc="pipe inner radius")
    height_m: float = setting(REQUIRED, unit="m", low=0.0, high=10.0, low_open=True, doc="pipe length")
    wall_thickness_m: float = setting(0.002, unit="m", low=0.0, high=0.5, low_open=True, doc="pipe wall thickness")
    material: str = setting("steel", doc="material of the pipe")
    lift_speed_m_per_s: float = setting(0.01, unit="m/s", low=0.0, high=10.0, low_open=True,
                                        doc="vertical speed of the pipe while it is raised")
    lift_height_m: float | None = setting(None, unit="m", low=0.0, high=10.0, low_open=True,
                                          doc="how far the pipe is raised (unset: the top of the loose fill plus "
                                              "one particle diameter)")
    rest_time_s: float = setting(1.0, unit="s", low=0.0, doc="from the pipe stopping to the end of the run")
    segments: int = setting(48, unit=DIMENSIONLESS, low=8, high=1024, doc="facets around the pipe")


@dataclass(frozen=True, kw_only=True)
class HopperSpec:
    """The stacking hopper: a conical funnel (inner diameters at inlet and outlet) whose outlet
    stands ``outlet_height_m`` above the plate, closed by a gate that slides away along +x at
    ``gate_speed_m_per_s`` when the test starts; the run ends ``discharge_time_s`` later."""

    inlet_diameter_m: float = setting(REQUIRED, unit="m", low=0.0, high=10.0, low_open=True,
                                      doc="inner diameter at the top")
    outlet_diameter_m: float = setting(REQUIRED, unit="m", low=0.0, high=10.0, low_open=True,
                                       doc="inner diameter at the bottom")
    height_m: float = setting(REQUIRED, unit="m", low=0.0, high=10.0, low_open=True, doc="height of the cone")
    outlet_height_m: float = setting(REQUIRED, unit="m", low=0.0, high=10.0, low_open=True,
                                     doc="bottom of the outlet above the plate")
    wall_thickness_m: float = setting(0.003, unit="m", low=0.0, high=0.5, low_open=True, doc="hopper wall thickness")
    material: str = setting("steel", doc="material of the hopper and its gate")
    gate_speed_m_per_s: float = setting(1.0, unit="m/s", low=0.0, high=20.0, low_open=True,
                                        doc="speed of the gate sliding away from the outlet")
    discharge_time_s: float = setting(REQUIRED, unit="s", low=0.0, low_open=True,
                                      doc="from the gate opening to the end of the run (discharge and rest)")
    segments: int = setting(48, unit=DIMENSIONLESS, low=8, high=1024, doc="facets around the hopper")

    def check(self, key: str) -> None:
        """The outlet must be narrower than the inlet, else :class:`ConfigError` naming the key."""
        if not self.outlet_diameter_m < self.inlet_diameter_m:
            raise ConfigError(f"{join(key, 'outlet_diameter_m')} = {self.outlet_diameter_m!r} m: must be below "
                              f"inlet_diameter_m = {self.inlet_diameter_m!r} m")


@dataclass(frozen=True, kw_only=True)
class ReposeAnalysisSpec:
    """Settings of :func:`~warpdem.analysis.repose.repose_angle` (its docstring: the method)."""

    bin_width_m: float | None = setting(None, unit="m", low=0.0, low_open=True,
                                        doc="ring width of the surface points (unset: the mean particle diameter)")
    sectors: int = setting(8, unit=DIMENSIONLESS, low=2, high=360, doc="azimuthal sectors of the spread")
    cap_fraction: float = setting(0.2, unit=DIMENSIONLESS, low=0.0, high=0.5, high_open=True,
                                  doc="top fraction of the heap height left out of the fit")
    toe_fraction: float = setting(0.2, unit=DIMENSIONLESS, low=0.0, high=0.5, high_open=True,
                                  doc="bottom fraction of the heap height left out of the fit")


@dataclass(frozen=True, kw_only=True)
class CalibrationSpec(ConventionsSpec):
    """A calibration scene file: ``experiment`` names the test, whose table (``cylinder`` or
    ``hopper``) is then required and the other refused; ``particle_scale`` multiplies every
    particle diameter."""

    experiment: str = setting(REQUIRED, choices=CALIBRATION_EXPERIMENTS, doc="the calibration test")
    name: str = setting(REQUIRED, doc="scene name, labels the outputs")
    description: str = setting("", doc="free text: what the scene models")
    reference: str = setting("", doc="paper and section the scene reproduces")
    seed: int = setting(0, unit=DIMENSIONLESS, low=0, high=2**63 - 1, doc="random seed of the fill")
    particle_scale: float = setting(1.0, unit=DIMENSIONLESS, low=0.25, high=10.0,
                                    doc="factor on every particle diameter (coarse graining)")
    soil_material: str = setting("soil", doc="material of the fill unless fill.material names one")
    plate_material: str = setting("steel", doc="material of the plate (the plane z = 0)")
    gravity_m_per_s2: list[float] = setting([0.0, 0.0, -9.81], unit="m/s^2", low=-100.0, high=100.0, length=3,
                                            doc="gravitational acceleration (x, y, z)")
    materials: dict[str, MaterialSpec] = setting(REQUIRED)
    interactions: list[InteractionSpec] = setting(REQUIRED)
    fill: FillSpec = setting(REQUIRED)
    cylinder: CylinderSpec | None = setting(None)
    hopper: HopperSpec | None = setting(None)
    run: RunSpec = setting(RunSpec())
    analysis: ReposeAnalysisSpec = setting(ReposeAnalysisSpec())
    applied_preset: str = setting("", doc="record: the preset that was applied")

    @property
    def fill_material(self) -> str:
        """The material of the fill particles."""
        return self.fill.material or self.soil_material

    @property
    def container_material(self) -> str:
        """The material of the pipe or hopper."""
        return (self.cylinder or self.hopper).material

    def check(self, key: str) -> None:
        """The experiment's own table is given and the other is not; every material named is
        defined, no pair is set twice and every pair the fill can touch is set; else
        :class:`ConfigError` naming the key."""
        own = "cylinder" if self.experiment == "repose_cylinder" else "hopper"
        other = "hopper" if own == "cylinder" else "cylinder"
        if getattr(self, own) is None:
            raise ConfigError(f"{own}: missing, experiment {self.experiment!r} needs its [{own}] table")
        if getattr(self, other) is not None:
            raise ConfigError(f"{other}: not used by experiment {self.experiment!r} (it takes [{own}])")
        pairs = check_interactions(self.materials, self.interactions)
        for k, m in (("fill.material" if self.fill.material else "soil_material", self.fill_material),
                     ("plate_material", self.plate_material), (f"{own}.material", self.container_material)):
            if m not in self.materials:
                raise ConfigError(f"{k} = {m!r}: unknown material, defined are {sorted(self.materials)}")
        for m in (self.fill_material, self.plate_material, self.container_material):
            if tuple(sorted((self.fill_material, m))) not in pairs:
                raise ConfigError(f"interactions: no entry for materials [{self.fill_material!r}, {m!r}]; add one "
                                  f"([[interactions]] materials = [{self.fill_material!r}, {m!r}])")


# --------------------------------------------------------------------------------------------
# geometry
# --------------------------------------------------------------------------------------------


def revolved_shell(r_bottom: float, r_top: float, height: float, thickness: float,
                   segments: int) -> tuple[np.ndarray, np.ndarray]:
    """A closed, outward-wound wall of revolution about the z axis (vertices m, flat triangle
    indices): inner radius ``r_bottom`` at z = 0 and ``r_top`` at z = ``height`` (a pipe when
    equal, a funnel when not), ``thickness`` (m) normal to the wall. The inner facets' mid-lines
    lie at the nominal radii (the polygon's vertices just outside them)."""
    slope = (r_top - r_bottom) / height
    out = thickness * math.sqrt(1.0 + slope * slope)  # radial offset of a wall ``thickness`` thick
    grow = 1.0 / math.cos(math.pi / segments)
    a = 2.0 * math.pi * np.arange(segments) / segments
    c, s = np.cos(a), np.sin(a)
    rings = [(r_bottom, 0.0), (r_top, height), (r_bottom + out, 0.0), (r_top + out, height)]  # ib, it, ob, ot
    v = np.concatenate([np.c_[rad * grow * c, rad * grow * s, np.full(segments, z)] for rad, z in rings])
    ib, it, ob, ot = (k * segments for k in range(4))
    f = []
    for j in range(segments):
        k = (j + 1) % segments
        f += [(ob + j, ob + k, ot + k), (ob + j, ot + k, ot + j)]   # outer wall, facing out
        f += [(ib + j, it + k, ib + k), (ib + j, it + j, it + k)]   # inner wall, facing the axis
        f += [(it + j, ot + k, it + k), (it + j, ot + j, ot + k)]   # top rim, facing up
        f += [(ib + j, ib + k, ob + k), (ib + j, ob + k, ob + j)]   # bottom rim, facing down
    return v, np.array(f, dtype=np.int32).reshape(-1)


def _lattice_fill(count: int, diameters: np.ndarray, spacing: float, z_bottom: float, z_top: float,
                  inner_radius: Callable[[float], float], wall_cos: float, rng: np.random.Generator,
                  key: str) -> np.ndarray:
    """Centres (m) of ``count`` particles on a loose cubic lattice ``spacing`` apart inside a
    container of revolution about z (inner radius ``inner_radius(z)`` for z in [``z_bottom``,
    ``z_top``], at the top radius above; ``wall_cos``: cosine of the wall's slope from the
    vertical), lowest layers first; each randomly shifted within the lattice's free space."""
    r_max = 0.5 * float(diameters.max())
    clear = _CLEARANCE * r_max
    free = 0.5 * (spacing - 2.0 * r_max) * 0.95  # shifts of neighbours together stay below their gap
    r_outer = max(inner_radius(z_bottom), inner_radius(z_top))
    n = int(r_outer / spacing) + 1
    g = np.arange(-n, n + 1) * spacing
    gx, gy = (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))
    out: list[np.ndarray] = []
    have = 0
    z = z_bottom + clear + free
    while have < count:
        rad = inner_radius(min(z, z_top)) if z <= z_top else inner_radius(z_top)
        # distance of the centre from a wall sloping at the wall's angle
        ok = (rad - np.hypot(gx, gy)) * wall_cos >= clear + free * math.sqrt(2.0)
        if not np.any(ok):
            raise ConfigError(f"{key}: the container is too narrow for a particle {2 * r_max:.4g} m wide at "
                              f"z = {z:.4g} m")
        layer = np.c_[gx[ok], gy[ok], np.full(int(ok.sum()), z)]
        out.append(layer)
        have += len(layer)
        z += spacing
    q = np.concatenate(out)[:count]
    return q + rng.uniform(-free, free, q.shape)


@dataclass
class _Container:
    """A container: its meshes (name, vertices (m), indices, start position (m), motion), the
    bottom and rim of its inside (z, m), its inner radius (m) at z and the cosine of its wall's
    slope from the vertical."""

    meshes: list[tuple[str, np.ndarray, np.ndarray, tuple[float, float, float], list[MotionSegment]]]
    z_bottom: float
    z_top: float
    inner_radius: Callable[[float], float]
    wall_cos: float


# --------------------------------------------------------------------------------------------
# the experiment
# --------------------------------------------------------------------------------------------


class CalibrationExperiment:
    """A validated calibration scene (module docstring), with the ``Experiment`` interface of
    :mod:`warpdem.scenes` that :func:`warpdem.run.run_experiment` takes: ``name``, ``config``
    (``load_calibration_dict(exp.config)`` rebuilds it), ``spec``, ``dt`` (s; :meth:`prepare`
    may shorten it), ``duration`` (s), ``start_time`` (s, when the pipe starts rising or the gate
    opens), ``tool_names``, ``record_interval_s`` (s), ``positions`` and ``radii`` (m, the loose
    fill), ``heap_below_z`` (m: particles below it are the heap's)."""

    builder_name = BUILDER_NAME

    def __init__(self, spec: CalibrationSpec, source: str = "<dict>") -> None:
        self.spec = s = spec
        self.source = source
        self.name = s.name
        self.config = to_dict(s)
        size = s.fill.size.scaled(s.particle_scale)
        rng = np.random.default_rng([s.seed, 1])
        d = size.sample(s.fill.particle_count, rng)
        self.radii = 0.5 * d
        d_max = float(size.bounds[1])
        mat = s.materials[s.fill_material]
        self.rayleigh_time_step = rayleigh_time_step(0.5 * size.bounds[0], mat.density_kg_per_m3,
                                                     mat.material(s.fill_material).shear_modulus, mat.poisson_ratio)
        if s.run.time_step_s is not None:
            check_range("run.time_step_s", s.run.time_step_s, 0.0, 0.4 * self.rayleigh_time_step,
                        low_inclusive=False, unit="s")
            self.dt = s.run.time_step_s
        else:
            self.dt = s.run.time_step_fraction * self.rayleigh_time_step
        self.record_interval_s = float(s.run.record_interval_s)
        self.start_time = s.fill.settle_time_s
        box = self._cylinder(d_max) if s.experiment == "repose_cylinder" else self._hopper(d_max)
        self.positions = _lattice_fill(s.fill.particle_count, d, s.fill.spacing * d_max, box.z_bottom, box.z_top,
                                       box.inner_radius, box.wall_cos, rng, "fill.particle_count")
        self.meshes = box.meshes
        self.tool_names = [m[0] for m in box.meshes]
        fill_top = float(self.positions[:, 2].max())
        g = float(np.linalg.norm(s.gravity_m_per_s2)) or 9.81
        fall = math.sqrt(2.0 * (fill_top - box.z_bottom) / g)
        if not s.fill.settle_time_s >= 1.5 * fall:
            raise ConfigError(f"fill.settle_time_s = {s.fill.settle_time_s!r} s: the loose fill ({fill_top:.4g} m "
                              f"high) needs {fall:.3g} s to fall; must be at least 1.5 x that, {1.5 * fall:.3g} s")
        if s.experiment == "repose_cylinder":
            c = s.cylinder
            lift = c.lift_height_m if c.lift_height_m is not None else fill_top + 1.5 * d_max
            self.lift_height_m = lift
            t_stop = self.start_time + lift / c.lift_speed_m_per_s
            name, v, idx, start, _ = self.meshes[0]
            self.meshes[0] = (name, v, idx, start, [MotionSegment(0.0), MotionSegment(self.start_time, (0.0, 0.0,
                              c.lift_speed_m_per_s)), MotionSegment(t_stop)])
            self.duration = t_stop + c.rest_time_s
            self.heap_below_z = lift  # under the raised pipe's rim
        else:
            self.duration = self.start_time + s.hopper.discharge_time_s
            self.heap_below_z = s.hopper.outlet_height_m
        self.critical_time_step = math.inf

    # -- containers ---------------------------------------------------------------------------
    def _cylinder(self, d_max: float) -> _Container:
        c = self.spec.cylinder
        v, idx = revolved_shell(c.inner_radius_m, c.inner_radius_m, c.height_m, c.wall_thickness_m, c.segments)
        return _Container(meshes=[("pipe", v, idx, (0.0, 0.0, 0.0), [])], z_bottom=0.0, z_top=c.height_m,
                          inner_radius=lambda _z: c.inner_radius_m, wall_cos=1.0)

    def _hopper(self, d_max: float) -> _Container:
        h = self.spec.hopper
        r0, r1 = 0.5 * h.outlet_diameter_m, 0.5 * h.inlet_diameter_m
        slope = (r1 - r0) / h.height_m
        if not h.outlet_diameter_m > 2.0 * d_max:
            raise ConfigError(f"hopper.outlet_diameter_m = {h.outlet_diameter_m!r} m: must be wider than two of the "
                              f"largest particles ({2.0 * d_max:.4g} m)")
        v, idx = revolved_shell(r0, r1, h.height_m, h.wall_thickness_m, h.segments)
        z0 = h.outlet_height_m
        # the gate: a plate under the outlet, wider than the hopper's bottom rim
        half = r0 + h.wall_thickness_m * math.sqrt(1.0 + slope * slope) + d_max
        thick = max(h.wall_thickness_m, 0.5 * d_max)
        gv, gi = _box_mesh((-half, -half, -thick), (half, half, 0.0))
        t_open = self.start_time
        t_gone = t_open + (2.0 * half + d_max) / h.gate_speed_m_per_s
        gate_motion = [MotionSegment(0.0), MotionSegment(t_open, (h.gate_speed_m_per_s, 0.0, 0.0)),
                       MotionSegment(t_gone)]
        meshes = [("hopper", v, idx, (0.0, 0.0, z0), []), ("gate", gv, gi, (0.0, 0.0, z0), gate_motion)]
        return _Container(meshes=meshes,
                          z_bottom=z0, z_top=z0 + h.height_m,
                          inner_radius=lambda z: r0 + slope * (min(max(z, z0), z0 + h.height_m) - z0),
                          wall_cos=1.0 / math.sqrt(1.0 + slope * slope))

    # -- build ----------------------------------------------------------------------------------
    def prepare(self, device: str = "cpu", cache_dir: str | os.PathLike | None = None,
                log: Log | None = None) -> tuple[Model, State, Solver]:
        """The model (the loose fill at rest, the plate, the container and its motion from t = 0),
        a fresh state and a solver; ``cache_dir`` is not used (the fill settles in the run)."""
        log = log or (lambda _m: None)
        s = self.spec
        conventions = s.contact_conventions
        b = ModelBuilder(gravity=tuple(s.gravity_m_per_s2))
        b.conventions = conventions
        used = []
        for m in (s.fill_material, s.plate_material, s.container_material):
            if m not in used:
                used.append(m)
                b.add_material(s.materials[m].material(m))
        for it in s.interactions:
            if all(m in used for m in it.materials):
                b.set_interaction(it.materials[0], it.materials[1], it.interaction(conventions))
        b.add_particles(self.positions, self.radii, s.fill_material, tags=1)
        b.add_plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), s.plate_material)
        for name, v, idx, start, motion in self.meshes:
            b.add_mesh(v, idx, s.container_material, position=start, motion=motion, name=name)
        model = b.finalize(device)
        state, solver = model.state(), Solver(model, gather_pairs=s.run.pair_forces == "gather")
        self.critical_time_step = model.critical_time_step
        self.dt = model_time_step(s.run, self.dt, solver)
        log(f"{self.name}: {model.particle_count} particles, dt {self.dt:.3g} s, {self.steps} steps for "
            f"{self.duration:.3g} s (the test starts at {self.start_time:.3g} s)")
        return model, state, solver

    @property
    def steps(self) -> int:
        """Steps of the run (:func:`~warpdem.runner.steps_for` its duration)."""
        return steps_for(self.duration, self.dt)

    # -- analysis and records ---------------------------------------------------------------------
    def analysis_parameters(self) -> dict:
        """No keywords of :func:`warpdem.analysis.compute_all`: the heap is measured by
        :meth:`pass_metrics`."""
        return {}

    def pass_metrics(self, params: dict, before: np.ndarray, after: np.ndarray, radii: np.ndarray,
                     tags: np.ndarray, time: np.ndarray, force: np.ndarray, tool_names: list[str], primary: str,
                     bonds: tuple[int, int] | None = None,
                     log: Log = lambda msg: None, volumes: np.ndarray | None = None) -> tuple[dict, str | None]:
        """The metrics of the run (what :func:`warpdem.run.run_experiment` writes to metrics.json,
        in place of :func:`warpdem.analysis.pass_metrics`): the angle of repose of the particles
        below the container at the end (``after``, m; ``radii``, m), ``heap_particle_fraction``
        (the heap is measured by its surface: ``volumes`` is not used).
        Returns (metrics, the error that stopped the fit or None)."""
        a = self.spec.analysis
        after = np.asarray(after, dtype=np.float64)
        radii = np.asarray(radii, dtype=np.float64)
        heap = after[:, 2] < self.heap_below_z
        metrics: dict[str, Any] = {"heap_particle_fraction": float(np.mean(heap))}
        try:
            if not np.any(heap):
                raise ConfigError(f"no heap: no particle is below the container (z < {self.heap_below_z:.4g} m)")
            top = float(np.max(after[heap, 2] + radii[heap]))
            if top > self.heap_below_z - 4.0 * float(np.max(radii)):
                # a heap up against the outlet is a column held by the container, not a free slope
                raise ConfigError(f"no free heap: the particles below the container reach {top:.4g} m, within two "
                                  f"particle diameters of its outlet at {self.heap_below_z:.4g} m (the outflow "
                                  f"choked: {100 * float(np.mean(heap)):.1f} % of the fill came out)")
            fit = repose_angle(after[heap], radii[heap], plate_z=0.0, bin_width=a.bin_width_m, sectors=a.sectors,
                               cap_fraction=a.cap_fraction, toe_fraction=a.toe_fraction)
        except ValueError as exc:
            error = f"repose_angle: {exc}"
            log(f"warpdem: warning: metrics incomplete: {error}")
            return metrics, error
        metrics.update(fit.metrics())
        return metrics, None

    def describe(self) -> dict:
        """JSON-able record: the resolved config and what follows from it."""
        return {
            "scene": self.name,
            "source": self.source,
            "experiment": self.spec.experiment,
            "config": copy.deepcopy(self.config),
            "particle_count": int(len(self.radii)),
            "dt_s": self.dt,
            "rayleigh_time_step_s": self.rayleigh_time_step,
            "critical_time_step_s": None if math.isinf(self.critical_time_step) else self.critical_time_step,
            "duration_s": self.duration,
            "test_start_s": self.start_time,
            "steps": self.steps,
            "loose_fill_top_m": float(self.positions[:, 2].max()),
            "heap_below_z_m": self.heap_below_z,
            "tools": [{"name": n, "start_m": list(p), "motion": [vars(m) for m in mo]}
                      for n, _v, _i, p, mo in self.meshes],
        }

    def cases(self) -> list[CalibrationExperiment]:
        """Just ``[self]``: a calibration scene has no sweep."""
        return [self]


# --------------------------------------------------------------------------------------------
# loading
# --------------------------------------------------------------------------------------------


def is_calibration(data: dict) -> bool:
    """Whether a scene table (a file's, after ``extends``) is a calibration experiment: it has the
    ``experiment`` key."""
    return isinstance(data, dict) and EXPERIMENT_KEY in data


def _build(data: dict, source: str) -> CalibrationExperiment:
    try:
        spec = from_dict(CalibrationSpec, data)
        return CalibrationExperiment(spec, source)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def load_calibration(path: str | os.PathLike, overrides: Sequence[str] = ()) -> CalibrationExperiment:
    """Read and validate a calibration scene file (TOML; ``extends``, presets and ``overrides``
    as for every scene file). Raises :class:`ConfigError`."""
    p = Path(path)
    data = read_scene_file(p)
    return _build(apply_preset_and_overrides(data, str(p), overrides), str(p))


def load_calibration_dict(config: dict, source: str = "<dict>") -> CalibrationExperiment:
    """:func:`load_calibration` from an already parsed table (e.g. ``exp.config``, to resume)."""
    if not isinstance(config, dict):
        raise ConfigError(f"{source}: a scene must be a table, got {type(config).__name__}")
    return _build(apply_preset_and_overrides(config, source, ()), source)


def load_any_scene(path: str | os.PathLike, overrides: Sequence[str] = ()) -> Experiment | CalibrationExperiment:
    """The experiment of any scene file: a calibration experiment when the file (after
    ``extends``) has the ``experiment`` key (:func:`load_calibration`), else the soil-bin tool
    pass (:func:`~warpdem.scenes.experiment.load_scene`)."""
    p = Path(path)
    if is_calibration(read_scene_file(p)):
        return load_calibration(p, overrides)
    return load_scene(p, overrides)


def keys_markdown() -> str:
    """The key table of a calibration scene file (every key with type, unit, range, default), in
    the form of ``scenes/README.md``'s "Keys" section."""
    lines = ["| key | type | unit | allowed | default |", "| --- | --- | --- | --- | --- |"]
    for key, tp, unit, allowed, default in schema_table(CalibrationSpec):
        tp = tp.removeprefix("a ").removeprefix("an ")
        lines.append(f"| `{key}` | {tp} | {unit} | {allowed.replace(' | ', ' / ')} | {default} |")
    return "\n".join(lines) + "\n"
