"""Soil bins: layered particle beds made by a particle factory, settled, cached and reused.

Frame (as everywhere in warpdem): the bin's floor is ``z = 0``, its inside spans
``0 <= x <= length`` (x is the direction of travel), ``0 <= y <= width``; the bed's nominal
surface is ``z = height``. Layer depth ranges are measured down from that surface, so a layer
``depth_range_m = [0.025, 0.05]`` holds the particles whose centres lie in
``height - 0.05 <= z <= height - 0.025``.

Particle factory
----------------
The bed is filled and settled **deposit by deposit from the bottom** (the way EDEM factories
fill layered bins). A deposit is one layer, or a run of adjacent layers of the same soil (same
size distribution, material and particle shape, no compaction): such layers are one soil the papers
only *colour* by depth (seed 001 "the soil was divided into five layers", seed 003's original
depth layers), so they are deposited together and their particles get the tag of the layer
their settled centre lies in. Layers that differ physically keep the tag they were made with
(later deposits compact the ones below, so such a boundary ends up within about a particle
diameter of its nominal depth; ``LayerReport.tag_purity`` says how well). Per deposit:

1. draw the particle diameters from its size distribution (enough particles for its volume at
   ``settle.packing_estimate``, plus ``settle.overfill``);
2. insert them without overlap, one per cell of a jittered lattice of shifted rows
   (:func:`~warpdem.scenes.insertion.insert_spheres_on_lattice`, cost linear in the count), in
   a column above the settled part that they fill at the loose ``settle.insertion_packing``
   (so the column is taller than the deposit);
3. settle everything under gravity, with zero initial velocities, until the kinetic energy per
   unit mass falls below ``settle.kinetic_energy_threshold_J_per_kg`` (after at least the free
   fall time of the column); ``settle.velocity_damping_per_s`` optionally damps all velocities
   while settling only -- it is never applied during a tool pass;
4. optionally compact the layer with a rigid plate, pressed (repeatedly, deeper each time) until
   the layer has the target bulk density, lifted, and let it settle again;
5. trim: remove the particles whose centre lies above the deposit's top; top up (repeat 2-5 for
   the missing volume) if the settled deposit did not reach its top.

A layer's particles are spheres or rigid multi-sphere bodies (:class:`ParticleShape`, e.g.
seed 000's dual spheres). A body is inserted as its bounding sphere (a lattice cell holds it
in any orientation) with a random orientation from the deposit's seeded generator; it settles,
is trimmed, tagged and ordered by its centre of mass, and its components stay contiguous in
the bed (the engine's body layout). Bonding (:class:`Bonding`) is made by the experiment at the
start of the pass.

A settled bed is saved as ``.npz`` under a cache folder, keyed by a hash of everything that
affects it (:meth:`SoilBin.cache_key`, the engine's source included): building the same bin
again loads the file. Each file holds a SHA-256 of its arrays; a file that cannot be read or
fails that check is named in the log, and the bed is settled again and the file replaced.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import time
import zipfile
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import warp as wp

from ..builder import ModelBuilder
from ..errors import ConfigError, check_range
from ..grid import spatial_order
from ..materials import Interaction, Material
from ..model import Model, MotionSegment
from ..params import DIMENSIONLESS
from ..provenance import BED_ENGINE_SOURCES, source_sha256
from ..runner import KineticEnergyStop, run_loop, steps_per_interval
from ..shapes import MultiSphereTemplate, dual_sphere, dual_sphere_mass_properties
from ..solver import Solver
from .insertion import insert_spheres_on_lattice
from .schema import REQUIRED, join, setting, validate

__all__ = [
    "BED_ALGORITHM_VERSION",
    "BED_ENGINE_SOURCES",
    "BOND_PAIR_KEYS",
    "BedCacheError",
    "BedContacts",
    "Bonding",
    "Compaction",
    "Layer",
    "LayerReport",
    "PARTICLE_TEMPLATES",
    "ParticleShape",
    "SettleSettings",
    "SettledBed",
    "SizeDistribution",
    "SoilBin",
    "default_cache_dir",
    "engine_source_hash",
    "layer_report",
]

BED_ALGORITHM_VERSION = 4
"""Part of every cache key: bump it when the particle factory changes, so old beds are not reused."""

def engine_source_hash() -> str:
    """SHA-256 of the source of every module in :data:`BED_ENGINE_SOURCES`
    (:func:`warpdem.provenance.source_sha256`).

    The key holds the engine's source, not a version number alone, because a version is bumped
    by hand and a physics change made without a bump reused a stale bed (0.988 N draught against
    0.862 N from a fresh bed); the source changes whenever the physics does."""
    return source_sha256(BED_ENGINE_SOURCES)


def _engine_record() -> dict[str, str]:
    """What of the engine is part of every cache key: warpdem's and Warp's versions and
    :func:`engine_source_hash`."""
    from .. import __version__

    return {"warpdem": __version__, "warp": wp.config.version, "source_sha256": engine_source_hash()}


class BedCacheError(ValueError):
    """A cached bed file that cannot be read or fails its checksum (the message says which)."""


_UNREADABLE = (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile, zlib.error)
"""What reading a truncated or garbled ``.npz`` raises (numpy, zipfile and zlib each their own)."""


def _arrays_checksum(arrays: dict[str, np.ndarray]) -> str:
    """SHA-256 over the name, dtype, shape and bytes of each array, in name order."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        head = json.dumps([name, a.dtype.str, list(a.shape)]).encode()
        h.update(len(head).to_bytes(8, "little") + head + a.tobytes())
    return h.hexdigest()

Log = Callable[[str], None]


def _quiet(_msg: str) -> None:
    pass


# --------------------------------------------------------------------------------------------
# settings (also the scene-file schema: see warpdem.scenes.config)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SizeDistribution:
    """Particle diameters of one layer (m, before the scene's ``particle_scale``).

    ``distribution`` selects which keys apply:

    * ``"uniform"``: diameters uniform in [``min_diameter_m``, ``max_diameter_m``] (EDEM's
      "random" size). Seed 000: 2.25-3.75 mm.
    * ``"discrete"``: ``diameters_m`` with ``fractions`` (sum 1), by ``fraction_basis``
      ``"number"`` or ``"mass"`` (sieve analyses are by mass, e.g. seed 001 Table 2). The counts
      are allotted exactly (largest remainder), then shuffled.
    * ``"normal"``: normal in diameter, ``mean_diameter_m``, ``std_diameter_m``, truncated to
      [``min_diameter_m``, ``max_diameter_m``] (default mean -/+ 3 std, which must stay > 0).
    """

    distribution: str = setting("uniform", choices=("uniform", "discrete", "normal"), doc="size law")
    min_diameter_m: float | None = setting(None, unit="m", low=0.0, low_open=True,
                                           doc="smallest diameter (uniform; normal: truncation)")
    max_diameter_m: float | None = setting(None, unit="m", low=0.0, low_open=True,
                                           doc="largest diameter (uniform; normal: truncation)")
    mean_diameter_m: float | None = setting(None, unit="m", low=0.0, low_open=True,
                                            doc="mean diameter (normal)")
    std_diameter_m: float | None = setting(None, unit="m", low=0.0, doc="standard deviation of the diameter (normal)")
    diameters_m: list[float] | None = setting(None, unit="m", low=0.0, low_open=True,
                                              doc="the diameters of the size classes (discrete)")
    fractions: list[float] | None = setting(None, unit=DIMENSIONLESS, low=0.0, high=1.0,
                                            doc="fraction of each size class, summing to 1 (discrete)")
    fraction_basis: str = setting("number", choices=("number", "mass"),
                                  doc="fractions by particle number or by mass (sieve analysis)")

    _KEYS = {
        "uniform": ("min_diameter_m", "max_diameter_m"),
        "discrete": ("diameters_m", "fractions"),
        "normal": ("mean_diameter_m", "std_diameter_m"),
    }
    _OPTIONAL = {"normal": ("min_diameter_m", "max_diameter_m"), "discrete": ("fraction_basis",)}

    def check(self, key: str) -> None:
        """Check that the keys given are exactly those the distribution takes and that their values
        fit together (one fraction per diameter, summing to 1; the smallest diameter (m) > 0 and
        below the largest), else raise :class:`ConfigError` naming the key."""
        need = self._KEYS[self.distribution]
        allowed = set(need) | set(self._OPTIONAL.get(self.distribution, ()))
        for f in dataclasses.fields(self):
            if f.name in ("distribution", "fraction_basis") and f.name not in allowed:
                continue
            v = getattr(self, f.name)
            if f.name in need and v is None:
                raise ConfigError(f"{join(key, f.name)}: missing, distribution '{self.distribution}' needs "
                                  f"{', '.join(need)}")
            if f.name not in allowed and f.name != "distribution" and v is not None:
                raise ConfigError(f"{join(key, f.name)} = {v!r}: not used by distribution "
                                  f"'{self.distribution}' (it takes {', '.join(sorted(allowed))})")
        if self.distribution == "discrete":
            d, p = self.diameters_m, self.fractions
            if not d:
                raise ConfigError(f"{join(key, 'diameters_m')} = {d!r}: must hold at least one diameter")
            if len(p) != len(d):
                raise ConfigError(f"{join(key, 'fractions')} = {p!r}: must hold one fraction per diameter "
                                  f"({len(d)})")
            if not math.isclose(sum(p), 1.0, abs_tol=1e-6):
                raise ConfigError(f"{join(key, 'fractions')} = {p!r}: must sum to 1 (sum {sum(p):g})")
        lo, hi = self.bounds
        if self.distribution == "uniform" and not lo < hi:
            raise ConfigError(f"{join(key, 'max_diameter_m')} = {hi!r} m: must exceed min_diameter_m = {lo!r} m")
        if self.distribution == "normal":
            if lo <= 0.0:
                raise ConfigError(f"{join(key, 'std_diameter_m')} = {self.std_diameter_m!r} m: mean - 3 std = "
                                  f"{lo:g} m is not > 0; give min_diameter_m (> 0)")
            if not lo < hi:
                raise ConfigError(f"{join(key, 'max_diameter_m')} = {hi!r} m: must exceed min_diameter_m = {lo!r} m")
            if self.std_diameter_m == 0.0:
                raise ConfigError(f"{join(key, 'std_diameter_m')} = 0.0 m: must be > 0 (use a discrete size)")

    @property
    def bounds(self) -> tuple[float, float]:
        """Smallest and largest diameter that can be drawn (m)."""
        if self.distribution == "uniform":
            return self.min_diameter_m, self.max_diameter_m
        if self.distribution == "discrete":
            return min(self.diameters_m), max(self.diameters_m)
        m, s = self.mean_diameter_m, self.std_diameter_m
        lo = m - 3.0 * s if self.min_diameter_m is None else self.min_diameter_m
        hi = m + 3.0 * s if self.max_diameter_m is None else self.max_diameter_m
        return lo, hi

    def scaled(self, factor: float) -> SizeDistribution:
        """The same distribution with every diameter multiplied by ``factor`` (coarse graining)."""
        kw = {}
        for name in ("min_diameter_m", "max_diameter_m", "mean_diameter_m", "std_diameter_m"):
            v = getattr(self, name)
            kw[name] = None if v is None else v * factor
        kw["diameters_m"] = None if self.diameters_m is None else [d * factor for d in self.diameters_m]
        return dataclasses.replace(self, **kw)

    def _number_fractions(self) -> np.ndarray:
        d = np.asarray(self.diameters_m, dtype=np.float64)
        p = np.asarray(self.fractions, dtype=np.float64)
        if self.fraction_basis == "mass":  # one density per layer: mass fraction ~ n d^3
            p = p / d**3
        return p / p.sum()

    def mean_cube(self) -> float:
        """E[d^3] by number (m^3): the mean particle volume is pi/6 of it."""
        lo, hi = self.bounds
        if self.distribution == "uniform":
            return (hi**4 - lo**4) / (4.0 * (hi - lo))
        if self.distribution == "discrete":
            return float(np.sum(self._number_fractions() * np.asarray(self.diameters_m) ** 3))
        from scipy.stats import truncnorm

        m, s = self.mean_diameter_m, self.std_diameter_m
        return float(truncnorm((lo - m) / s, (hi - m) / s, loc=m, scale=s).moment(3))

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` diameters (m)."""
        lo, hi = self.bounds
        if self.distribution == "uniform":
            return rng.uniform(lo, hi, n)
        if self.distribution == "discrete":
            p = self._number_fractions()
            exact = p * n
            counts = np.floor(exact).astype(np.int64)
            rest = np.argsort(-(exact - counts), kind="stable")[: n - counts.sum()]
            counts[rest] += 1
            d = np.repeat(np.asarray(self.diameters_m, dtype=np.float64), counts)
            return rng.permutation(d)
        m, s = self.mean_diameter_m, self.std_diameter_m
        out = np.empty(0)
        while out.size < n:  # rejection keeps the truncated normal exact
            x = rng.normal(m, s, 2 * (n - out.size) + 16)
            out = np.concatenate([out, x[(x >= lo) & (x <= hi)]])
        return out[:n]


@dataclass(frozen=True)
class Compaction:
    """A rigid plate pressed onto a freshly settled layer, down to the height at which the
    layer's particle mass has ``target_bulk_density_kg_per_m3``, held, lifted; the layer then
    settles again (soil bins are compacted in lifts before tests, e.g. seed 001 Sec. 2.2)."""

    target_bulk_density_kg_per_m3: float = setting(REQUIRED, unit="kg/m^3", low=0.0,
                                                   low_open=True,
                                                   doc="bulk density of the layer after compaction")
    plate_speed_m_per_s: float = setting(0.1, unit="m/s", low=0.0, high=2.0, low_open=True,
                                         doc="plate speed, down and up")
    hold_time_s: float = setting(0.02, unit="s", low=0.0, high=5.0, doc="plate held at the press depth")
    max_presses: int = setting(4, unit=DIMENSIONLESS, low=1, high=20,
                               doc="presses, each deeper, until the target is reached")
    tolerance: float = setting(0.02, unit=DIMENSIONLESS, low=0.0, high=0.5,
                               doc="relative shortfall of bulk density accepted")


PARTICLE_TEMPLATES = ("sphere", "dual_sphere")
"""Particle shapes a layer may hold (:class:`ParticleShape`)."""


@dataclass(frozen=True)
class ParticleShape:
    """The shape of a layer's particles, sized by the diameter its size distribution draws.

    * ``"sphere"``: one sphere of that diameter.
    * ``"dual_sphere"``: a rigid body of two spheres of that diameter whose centres lie
      ``center_distance_ratio`` diameters apart (1: touching; seed 000's "dual spherical ball"
      particles). Mass and inertia are those of the union (:class:`~warpdem.shapes.DualSphereTemplate`,
      closed form); contacts are the components' (docs/physics.md, "Multi-sphere particles").
    """

    template: str = setting("sphere", choices=PARTICLE_TEMPLATES,
                            doc="particle shape: one sphere, or a rigid body of two equal spheres")
    center_distance_ratio: float | None = setting(None, unit=DIMENSIONLESS, low=0.0, high=1.0, low_open=True,
                                                  doc="dual_sphere: distance between the two centres / sphere "
                                                      "diameter (1: touching)")

    _KEYS = {"sphere": (), "dual_sphere": ("center_distance_ratio",)}

    def check(self, key: str) -> None:
        """Check that the keys given are exactly those the template takes, else raise
        :class:`ConfigError` naming the key."""
        need = self._KEYS[self.template]
        for f in dataclasses.fields(self):
            if f.name == "template":
                continue
            v = getattr(self, f.name)
            if f.name in need and v is None:
                raise ConfigError(f"{join(key, f.name)}: missing, template '{self.template}' needs "
                                  f"{', '.join(need)}")
            if f.name not in need and v is not None:
                raise ConfigError(f"{join(key, f.name)} = {v!r}: not used by template '{self.template}'"
                                  + (f" (it takes {', '.join(need)})" if need else " (it takes no parameters)"))

    @property
    def is_sphere(self) -> bool:
        """Whether the particles are single spheres (no rigid bodies)."""
        return self.template == "sphere"

    def body_template(self, diameter: float) -> MultiSphereTemplate:
        """The rigid-body template of a particle of ``diameter`` (m) (not for spheres), about its
        centre of mass; its principal axes are the template's own axes, so a body's rotation in
        the engine's state (principal frame to world) is its template's."""
        return dual_sphere(diameter, self.center_distance_ratio)

    @property
    def components(self) -> int:
        """Spheres per particle."""
        return 1 if self.is_sphere else 2

    @property
    def bounding_ratio(self) -> float:
        """Diameter of the smallest sphere about the centre of mass that holds the particle, over
        the drawn diameter."""
        return 1.0 if self.is_sphere else 1.0 + self.center_distance_ratio

    @property
    def volume_ratio(self) -> float:
        """Particle volume over that of a sphere of the drawn diameter."""
        if self.is_sphere:
            return 1.0
        return dual_sphere_mass_properties(0.5, self.center_distance_ratio, 1.0).volume / (math.pi / 6.0)


@dataclass(frozen=True)
class Layer:
    """One soil layer.

    ``depth_range_m`` = [top, bottom], m below the nominal bed surface; the layers of a bin tile
    0 .. bin height. ``tag`` is an integer carried by every particle of the layer (colouring and
    layer mixing, e.g. seed 003's P_ti). ``material`` names a material (default: the scene's
    ``soil_material``). ``shape`` is the particle shape (:class:`ParticleShape`: spheres, or rigid
    dual spheres of the drawn diameter).
    """

    name: str = setting(REQUIRED, doc="layer name in reports")
    tag: int = setting(REQUIRED, unit=DIMENSIONLESS, low=0, high=2**31 - 1,
                       doc="integer carried by every particle of the layer")
    depth_range_m: list[float] = setting(REQUIRED, unit="m", low=0.0, length=2,
                                         doc="[top, bottom] below the nominal bed surface")
    size: SizeDistribution = setting(REQUIRED)
    material: str | None = setting(None, doc="material of the particles (unset: the scene's soil_material)")
    shape: ParticleShape = setting(ParticleShape())
    compaction: Compaction | None = setting(None)

    def check(self, key: str) -> None:
        """Check that the layer's bottom lies below its top, else raise :class:`ConfigError` naming
        the key."""
        top, bottom = self.depth_range_m
        if not bottom > top:
            raise ConfigError(f"{join(key, 'depth_range_m')} = {self.depth_range_m!r} m: must be [top, bottom] "
                              f"with bottom > top")

    @property
    def thickness(self) -> float:
        """Thickness of the layer (m)."""
        return self.depth_range_m[1] - self.depth_range_m[0]


BOND_PAIR_KEYS = ("normal_stiffness_N_per_m3", "shear_stiffness_N_per_m3", "critical_normal_stress_Pa",
                  "critical_shear_stress_Pa")
"""The :class:`Bonding` parameters a soil pair may set for itself (``interactions.N.bond_<key>``,
e.g. one set per moisture of seed 000 Table 1); the bond radius and gap are the bed's."""


@dataclass(frozen=True)
class Bonding:
    """Bonds between the soil particles of the settled bed, made at the start of the pass (EDEM
    "Hertz-Mindlin with bonding", seed 000 Table 1; the engine's bonded-particle model,
    docs/physics.md): every soil-soil pair whose surfaces are closer than ``gap_m`` bonds, with
    these parameters, or for a soil pair the ones its interaction sets itself
    (``interactions.N.bond_normal_stiffness_N_per_m3``, ... :data:`BOND_PAIR_KEYS`). A body's
    components bond with other particles, never with each other (they are one rigid body).

    The stiffnesses are the engine's and EDEM's, per unit bond area (N/m^3): a bond's normal
    spring is ``normal_stiffness x pi bond_radius^2`` (N/m). A stiffness quoted per bond
    (N/m) is that spring: divide it by the bond area."""

    enabled: bool = setting(False, doc="bond the settled bed at the start of the pass")
    bond_radius_m: float | None = setting(None, unit="m", low=0.0, low_open=True, doc="bonded disc radius")
    gap_m: float = setting(0.0, unit="m", low=0.0, doc="pairs whose surfaces are closer than this bond (0: touching)")
    normal_stiffness_N_per_m3: float | None = setting(None, unit="N/m^3", low=0.0, low_open=True,
                                                      doc="bond normal stiffness per unit area")
    shear_stiffness_N_per_m3: float | None = setting(None, unit="N/m^3", low=0.0, low_open=True,
                                                     doc="bond shear stiffness per unit area")
    critical_normal_stress_Pa: float | None = setting(None, unit="Pa", low=0.0, low_open=True,
                                                      doc="normal stress at which a bond breaks")
    critical_shear_stress_Pa: float | None = setting(None, unit="Pa", low=0.0, low_open=True,
                                                     doc="shear stress at which a bond breaks")

    def check(self, key: str) -> None:
        """Check that enabled bonding has a bond radius, else raise :class:`ConfigError` naming
        it (the other parameters may come from the soil pairs: :meth:`missing`)."""
        if self.enabled and self.bond_radius_m is None:
            missing = ["bond_radius_m", *(k for k in BOND_PAIR_KEYS if getattr(self, k) is None)]
            raise ConfigError(f"{join(key, 'bond_radius_m')}: bonding.enabled = true needs it (and all of "
                              f"{', '.join(missing)}, or the soil pairs' own)")

    def missing(self, pair: dict[str, float | None]) -> list[str]:
        """The :data:`BOND_PAIR_KEYS` that neither this table nor ``pair`` (a soil pair's own,
        None where unset) gives."""
        return [k for k in BOND_PAIR_KEYS if getattr(self, k) is None and pair.get(k) is None]

    def parameters(self, pair: dict[str, float | None] | None = None) -> dict[str, float]:
        """The engine's bond parameters (``ModelBuilder.set_interaction`` keywords, SI) of a soil
        pair: this table's, each replaced by the pair's own where ``pair`` gives it."""
        v = {k: getattr(self, k) for k in BOND_PAIR_KEYS}
        v.update({k: x for k, x in (pair or {}).items() if x is not None})
        return {"bond_radius": self.bond_radius_m, "bond_normal_stiffness": v["normal_stiffness_N_per_m3"],
                "bond_shear_stiffness": v["shear_stiffness_N_per_m3"],
                "bond_critical_normal_stress": v["critical_normal_stress_Pa"],
                "bond_critical_shear_stress": v["critical_shear_stress_Pa"]}


@dataclass(frozen=True)
class SettleSettings:
    """How the particle factory fills and settles the bed (see the module docs)."""

    time_step_fraction: float = setting(0.35, unit=DIMENSIONLESS, low=0.0, high=0.5, low_open=True,
                                        doc="settling dt / Rayleigh time step")
    # 5e-5 J/kg = rms speed 1 cm/s: micrometre oscillations in place. Resting beds in the engine
    # keep a residue of 1-3e-5 J/kg with rolling friction or heavy damping, so lower values may
    # never be reached (the factory then stops at max_time_s and says so).
    kinetic_energy_threshold_J_per_kg: float = setting(5e-5, unit="J/kg", low=0.0, low_open=True,
                                                       doc="settled when kinetic energy / mass is below")
    min_time_s: float = setting(0.05, unit="s", low=0.0, doc="settle at least this long (plus the fall time)")
    max_time_s: float = setting(2.0, unit="s", low=0.0, low_open=True, doc="give up (and say so) after")
    check_interval_s: float = setting(0.005, unit="s", low=0.0, low_open=True,
                                      doc="interval between checks of the kinetic energy")
    velocity_damping_per_s: float = setting(0.0, unit="1/s", low=0.0, high=1000.0,
                                            doc="global damping while settling only (v *= exp(-c dt))")
    # loose: the longer fall settles beds at least as densely as random sequential insertion
    # did, and a finer soil sinks into a coarser one below as little (benchmarks/bench_bed_density.py)
    insertion_packing: float = setting(0.15, unit=DIMENSIONLESS, low=0.01, high=0.45,
                                       doc="solids fraction of the insertion column")
    packing_estimate: float = setting(0.55, unit=DIMENSIONLESS, low=0.2, high=0.74,
                                      doc="settled solids fraction, sizes the count")
    overfill: float = setting(0.08, unit=DIMENSIONLESS, low=0.0, high=1.0, doc="extra particles per layer, trimmed")
    max_top_ups: int = setting(3, unit=DIMENSIONLESS, low=0, high=20,
                               doc="further fills of a deposit that settled short of its top")


# --------------------------------------------------------------------------------------------
# per-layer report
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LayerReport:
    """What the settled bed achieved in one layer's depth range (centres counted).

    bulk density = mass of the particles whose centres lie in the range / (length x width x
    thickness); porosity = 1 - solids fraction (sum of those particles' volumes / the same
    volume); ``tag_purity`` = fraction of them that carry the layer's tag."""

    name: str
    tag: int
    depth_range_m: tuple[float, float]
    particle_count: int
    tagged_count: int
    mass_kg: float
    bulk_density_kg_per_m3: float
    solids_fraction: float
    porosity: float
    tag_purity: float


def layer_report(
    positions: np.ndarray,
    radii: np.ndarray,
    densities: np.ndarray,
    tags: np.ndarray,
    length: float,
    width: float,
    height: float,
    layers: Sequence[Layer],
    volumes: np.ndarray | None = None,
) -> list[LayerReport]:
    """:class:`LayerReport` of each layer for particles (m, m, kg/m^3, tags) in a bin;
    ``volumes`` (m^3) of each particle, default the spheres' (a body's components share its
    volume: :meth:`SoilBin.particle_volumes`)."""
    z = np.asarray(positions)[:, 2]
    vol = 4.0 / 3.0 * math.pi * np.asarray(radii, dtype=np.float64) ** 3 if volumes is None else np.asarray(volumes)
    mass = vol * densities
    out = []
    for layer in layers:
        top, bottom = layer.depth_range_m
        z_lo, z_hi = height - bottom, height - top
        # each boundary belongs to one layer (the one above it); the top layer also takes
        # centres right at the surface
        inside = (z >= z_lo) & ((z <= z_hi) if top == 0.0 else (z < z_hi))
        v = length * width * layer.thickness
        n = int(inside.sum())
        solids = float(vol[inside].sum()) / v
        out.append(LayerReport(
            name=layer.name, tag=int(layer.tag), depth_range_m=(float(top), float(bottom)), particle_count=n,
            tagged_count=int(np.sum(tags == layer.tag)), mass_kg=float(mass[inside].sum()),
            bulk_density_kg_per_m3=float(mass[inside].sum()) / v, solids_fraction=solids, porosity=1.0 - solids,
            tag_purity=float(np.mean(tags[inside] == layer.tag)) if n else 0.0,
        ))
    return out


# --------------------------------------------------------------------------------------------
# settled bed (what the cache holds)
# --------------------------------------------------------------------------------------------


def _pairs_lower_first(a: np.ndarray, b: np.ndarray, history: np.ndarray) -> tuple:
    """Particle pairs (``b >= 0``) with the lower index first: a swapped pair's tangential
    spring is reversed (the two particles of a pair see it opposite)."""
    swap = (b >= 0) & (b < a)
    a, b, history = a.copy(), b.copy(), history.copy()
    a[swap], b[swap] = b[swap], a[swap]
    history[swap, :3] *= -1.0
    return a, b, history


@dataclass
class BedContacts:
    """The contacts of a settled bed, each once, so that a run can start from them (a bed at
    rest under friction holds its weight partly by its tangential springs): ``particle`` and
    ``partner`` are bed indices, ``particle < partner``, or ``partner = -1 - k`` for wall
    plane k; ``history`` (m, 4) the tangential spring (m, as ``particle`` sees it) and the
    largest overlap (m)."""

    particle: np.ndarray
    partner: np.ndarray
    history: np.ndarray

    @classmethod
    def none(cls) -> BedContacts:
        """No contacts."""
        return cls(np.zeros(0, np.int32), np.zeros(0, np.int32), np.zeros((0, 4), np.float32))

    @classmethod
    def from_state(cls, state, plane_count: int) -> BedContacts:
        """The contacts of ``state`` with particles and planes (contacts with meshes are left
        out)."""
        n = state.particle_q.shape[0]
        i, partner, history = state.contacts()
        wall = partner - n
        keep = (partner < n) | (wall < plane_count)
        i, partner, wall, history = i[keep], partner[keep], wall[keep], history[keep]
        return cls(i, np.where(partner < n, partner, -1 - wall).astype(np.int32), history)

    def for_model(self, particle_count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The contacts as a model of the bed (:meth:`SoilBin.builder`) numbers them, for
        :meth:`State.load_contacts`: ``(i, partner, history)``, walls as particle count + plane."""
        return self.particle, np.where(self.partner >= 0, self.partner, particle_count - 1 - self.partner), self.history

    def renumbered(self, new_of_old: np.ndarray) -> BedContacts:
        """The contacts after the bed's particles were renumbered (``new_of_old[k]`` = -1: k
        was removed, and its contacts with it)."""
        a = new_of_old[self.particle]
        b = np.where(self.partner >= 0, new_of_old[np.maximum(self.partner, 0)], self.partner)
        keep = (a >= 0) & ((self.partner < 0) | (b >= 0))
        return BedContacts(*_pairs_lower_first(a[keep], b[keep], self.history[keep]))


@dataclass
class BedBodies:
    """The rigid multi-sphere bodies among a bed's particles: ``body`` (per particle, the index
    of its body, -1 for a free sphere; a body's components are contiguous, bodies in order),
    ``positions`` (centres of mass, m, (bodies, 3)) and ``rotations`` (template frame to world,
    quaternions x, y, z, w, (bodies, 4); the templates' principal frames are their own, so this
    is the engine's ``body_rot``). A body's template is its layer's shape at the diameter of its
    components."""

    body: np.ndarray
    positions: np.ndarray
    rotations: np.ndarray

    @classmethod
    def none(cls, particle_count: int) -> BedBodies:
        """No bodies among ``particle_count`` free spheres."""
        return cls(np.full(particle_count, -1, np.int32), np.zeros((0, 3)), np.zeros((0, 4)))

    @property
    def count(self) -> int:
        """Bodies."""
        return int(len(self.positions))

    def unit_centres(self, q: np.ndarray) -> np.ndarray:
        """Per particle, the centre (m) that places it: its own for a free sphere, its body's
        centre of mass for a component (trimming, depth tags and order go by it)."""
        comp = self.body >= 0
        if not comp.any():
            return q
        out = np.array(q, dtype=np.float64, copy=True)
        out[comp] = self.positions[self.body[comp]]
        return out

    def subset(self, keep: np.ndarray) -> BedBodies:
        """The bodies of the particles ``keep`` (a mask or ordered index array keeping whole bodies,
        bodies renumbered in their new order)."""
        body = self.body[keep]
        comp = body >= 0
        if not comp.any():
            return BedBodies.none(len(body))
        first = np.r_[True, body[1:] != body[:-1]] & comp
        old = body[first]
        new_of_old = np.full(self.count, -1, np.int64)
        new_of_old[old] = np.arange(len(old))
        return BedBodies(np.where(comp, new_of_old[np.maximum(body, 0)], -1).astype(np.int32),
                         self.positions[old], self.rotations[old])

    def concatenated(self, other: BedBodies) -> BedBodies:
        """These particles followed by ``other``'s."""
        return BedBodies(np.concatenate([self.body, np.where(other.body >= 0, other.body + self.count, -1)]
                                        ).astype(np.int32),
                         np.concatenate([self.positions, other.positions]),
                         np.concatenate([self.rotations, other.rotations]))


@dataclass
class SettledBed:
    """Particles of a settled bin: centres (m, float32), radii (m, float32), tags, the index of
    the layer each particle was made for, its material (index into ``material_names``), the
    per-layer report, ``info`` (how it was made: settle times, steps, wall time, device,
    cache key, ...), the contacts it came to rest with (:class:`BedContacts`) and its rigid
    bodies (:class:`BedBodies`: ``body`` per particle, ``body_positions``, ``body_rotations``;
    none in a bed of spheres)."""

    positions: np.ndarray
    radii: np.ndarray
    tags: np.ndarray
    layer_index: np.ndarray
    material_index: np.ndarray
    material_names: list[str]
    report: list[LayerReport]
    info: dict = field(default_factory=dict)
    contacts: BedContacts = field(default_factory=BedContacts.none)
    body: np.ndarray | None = None
    body_positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    body_rotations: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.float32))

    def __post_init__(self) -> None:
        if self.body is None:
            self.body = np.full(len(self.radii), -1, np.int32)

    @property
    def bodies(self) -> BedBodies:
        """The bed's rigid bodies."""
        return BedBodies(self.body, self.body_positions, self.body_rotations)

    @property
    def count(self) -> int:
        """Particles in the bed."""
        return int(len(self.radii))

    def save(self, path: str | os.PathLike) -> None:
        """Write an ``.npz`` atomically (a temporary file, then renamed), with a SHA-256 of its
        arrays (``checksum``) that :meth:`load` checks."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {"info": self.info, "material_names": self.material_names,
                "report": [dataclasses.asdict(r) for r in self.report]}
        arrays = dict(positions=self.positions, radii=self.radii, tags=self.tags,
                      layer_index=self.layer_index, material_index=self.material_index,
                      contact_particle=self.contacts.particle, contact_partner=self.contacts.partner,
                      contact_history=self.contacts.history, body=self.body,
                      body_positions=self.body_positions, body_rotations=self.body_rotations,
                      meta=np.array(json.dumps(meta)))
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp.npz")
        try:
            np.savez_compressed(tmp, checksum=np.array(_arrays_checksum(arrays)), **arrays)
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)

    @classmethod
    def load(cls, path: str | os.PathLike) -> SettledBed:
        """The bed saved at ``path`` by :meth:`save`; :class:`BedCacheError` where the file cannot
        be read (truncated, garbled) or its arrays do not match its checksum (a particle missing
        or moved)."""
        try:
            with np.load(path, allow_pickle=False) as f:
                arrays = {k: f[k] for k in f.files}
        except _UNREADABLE as exc:
            raise BedCacheError(f"unreadable ({type(exc).__name__}: {exc})") from exc
        stored = arrays.pop("checksum", None)
        if stored is None:
            raise BedCacheError("holds no checksum")
        if str(stored) != _arrays_checksum(arrays):
            raise BedCacheError("checksum mismatch: its particles are not those it was saved with")
        try:
            meta = json.loads(str(arrays["meta"]))
            report = [LayerReport(**{**r, "depth_range_m": tuple(r["depth_range_m"])}) for r in meta["report"]]
            contacts = BedContacts(arrays["contact_particle"], arrays["contact_partner"], arrays["contact_history"])
            return cls(positions=arrays["positions"], radii=arrays["radii"], tags=arrays["tags"],
                       layer_index=arrays["layer_index"], material_index=arrays["material_index"],
                       material_names=list(meta["material_names"]), report=report, info=meta["info"],
                       contacts=contacts,
                       **{k: arrays[k] for k in ("body", "body_positions", "body_rotations") if k in arrays})
        except _UNREADABLE as exc:
            raise BedCacheError(f"unreadable ({type(exc).__name__}: {exc})") from exc


def default_cache_dir() -> Path:
    """``$WARPDEM_CACHE`` if set, else ``~/.cache/warpdem/beds``."""
    env = os.environ.get("WARPDEM_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "warpdem" / "beds"


# --------------------------------------------------------------------------------------------
# the bin
# --------------------------------------------------------------------------------------------


def _box_mesh(lower: Sequence[float], upper: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """Closed, outward-wound box (vertices m, flat triangle indices) -- the compaction plate."""
    (x0, y0, z0), (x1, y1, z1) = lower, upper
    v = np.array([(x0, y0, z0), (x1, y0, z0), (x1, y1, z0), (x0, y1, z0),
                  (x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)], dtype=np.float64)
    f = [(0, 2, 1), (0, 3, 2), (4, 5, 6), (4, 6, 7), (0, 1, 5), (0, 5, 4),
         (1, 2, 6), (1, 6, 5), (2, 3, 7), (2, 7, 6), (3, 0, 4), (3, 4, 7)]
    return v, np.array(f, dtype=np.int32).reshape(-1)


@dataclass
class SoilBin:
    """A rectangular soil bin (m) with layers, ready to be filled by the particle factory.

    ``materials`` maps names to :class:`~warpdem.Material` (it may hold more than the bin uses,
    e.g. the tools'); ``interactions`` maps sorted material-name pairs to
    :class:`~warpdem.Interaction`. Every layer's ``material`` must be set (a name in
    ``materials``). Walls (floor and four sides) are planes of ``wall_material``.
    """

    length_m: float
    width_m: float
    height_m: float
    layers: list[Layer]
    materials: dict[str, Material]
    interactions: dict[tuple[str, str], Interaction]
    wall_material: str
    settle: SettleSettings = field(default_factory=SettleSettings)
    seed: int = 0
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    restitution_model: str = "exact"

    def __post_init__(self) -> None:
        for k, v in (("length_m", self.length_m), ("width_m", self.width_m), ("height_m", self.height_m)):
            check_range(f"bin.{k}", v, 0.0, None, low_inclusive=False, unit="m")
        validate(self.settle, "settle")
        for i, layer in enumerate(self.layers):
            validate(layer, join("layers", i))
        check_layers(self.layers, self.height_m, self.materials)
        if self.wall_material not in self.materials:
            raise ConfigError(f"bin.wall_material = {self.wall_material!r}: unknown, defined are "
                              f"{sorted(self.materials)}")

    # -- materials ---------------------------------------------------------------------------
    @property
    def soil_materials(self) -> list[str]:
        """Names of the layers' materials, sorted."""
        return sorted({layer.material for layer in self.layers})

    def used_materials(self, extra: Sequence[str] = ()) -> list[str]:
        """Material names in a stable order: soils, the wall, then ``extra`` (tools)."""
        out = list(self.soil_materials)
        for m in (self.wall_material, *extra):
            if m not in out:
                out.append(m)
        return out

    def interaction(self, a: str, b: str) -> Interaction:
        """The interaction of materials ``a`` and ``b`` (in either order), else
        :class:`ConfigError` saying how to add it."""
        it = self.interactions.get(tuple(sorted((a, b))))
        if it is None:
            raise ConfigError(f"interactions: no entry for materials [{a!r}, {b!r}]; add one "
                              f"([[interactions]] materials = [{a!r}, {b!r}])")
        return it

    def builder(self, bed: SettledBed | None = None, extra_materials: Sequence[str] = (),
                particles: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None,
                bodies: tuple[BedBodies, np.ndarray] | None = None) -> ModelBuilder:
        """A :class:`ModelBuilder` with the used materials, their interactions (every pair of a
        particle material with any used material must be defined), the bin walls and the
        particles of ``bed`` (or ``particles`` = (positions, radii, tags, material index into
        :attr:`soil_materials`), with ``bodies`` = (:class:`BedBodies`, layer index of each
        particle) where some are rigid bodies), in their order: free spheres as spheres, each
        body as a rigid body of its layer's shape."""
        names = self.used_materials(extra_materials)
        b = ModelBuilder(gravity=self.gravity, restitution_model=self.restitution_model)
        for n in names:
            b.add_material(self.materials[n])
        for i, a in enumerate(names):
            for c in names[i:]:
                if a in self.soil_materials or c in self.soil_materials:
                    b.set_interaction(a, c, self.interaction(a, c))
        if bed is not None:
            particles = (bed.positions, bed.radii, bed.tags,
                         np.array([self.soil_materials.index(bed.material_names[k]) for k in bed.material_index]))
            bodies = (bed.bodies, bed.layer_index)
        if particles is not None:
            q, r, tags, mat = particles
            if bodies is None or not np.any(bodies[0].body >= 0):
                if len(r):  # in their order (a bed's is its cell order), each with its soil
                    b.add_particles(q, r, np.asarray(self.soil_materials)[np.asarray(mat)], tags=tags)
            else:
                self._add_with_bodies(b, q, r, tags, np.asarray(mat), *bodies)
        # the box's planes are the model's first boundaries: BedContacts numbers its walls by them
        b.add_box((0.0, 0.0, 0.0), (self.length_m, self.width_m, self.height_m + 1.0), self.wall_material)
        return b

    def _add_with_bodies(self, b: ModelBuilder, q, r, tags, mat, bodies: BedBodies, layer_of) -> None:
        """Add runs of free spheres and single bodies in the particles' order."""
        names = np.asarray(self.soil_materials)
        body = bodies.body
        n = len(r)
        starts = np.flatnonzero(np.r_[True, body[1:] != body[:-1]])
        ends = np.r_[starts[1:], n]
        for i, j in zip(starts, ends):
            if body[i] < 0:
                b.add_particles(q[i:j], r[i:j], names[mat[i:j]], tags=tags[i:j])
            else:
                k = int(body[i])
                template = self.layers[int(layer_of[i])].shape.body_template(2.0 * float(r[i]))
                b.add_bodies(template, bodies.positions[k:k + 1], str(names[mat[i]]),
                             rotations=bodies.rotations[k:k + 1], tags=int(tags[i]))

    def particle_volumes(self, r: np.ndarray, layer_of: np.ndarray, bodies: BedBodies) -> np.ndarray:
        """Volume (m^3) of each particle: a free sphere's own; a body's components share the
        body's volume equally (its components are equal spheres)."""
        vol = 4.0 / 3.0 * math.pi * np.asarray(r, dtype=np.float64) ** 3
        comp = bodies.body >= 0
        if comp.any():
            factor = np.array([layer.shape.volume_ratio / layer.shape.components for layer in self.layers])
            vol[comp] *= factor[np.asarray(layer_of)[comp]]
        return vol

    # -- cache ---------------------------------------------------------------------------------
    def cache_key(self) -> str:
        """SHA-256 of everything that affects the settled bed: geometry, layers (with their
        scaled sizes), the materials and interactions the bed uses, settle settings, seed,
        gravity, restitution model, :data:`BED_ALGORITHM_VERSION` and the engine that settles it
        (warpdem's and Warp's versions and :func:`engine_source_hash`; not the device)."""
        names = self.used_materials()
        record = {
            "version": BED_ALGORITHM_VERSION,
            "engine": _engine_record(),
            "bin": [self.length_m, self.width_m, self.height_m, self.wall_material],
            "layers": [_layer_record(layer) for layer in self.layers],
            "materials": {n: dataclasses.asdict(self.materials[n]) for n in names},
            "interactions": {f"{a}|{c}": dataclasses.asdict(self.interaction(a, c))
                             for i, a in enumerate(names) for c in names[i:]
                             if a in self.soil_materials or c in self.soil_materials},
            "settle": dataclasses.asdict(self.settle),
            "seed": self.seed,
            "gravity": list(self.gravity),
            "restitution_model": self.restitution_model,
        }
        return hashlib.sha256(json.dumps(record, sort_keys=True).encode()).hexdigest()

    def cache_path(self, cache_dir: str | os.PathLike | None = None) -> Path:
        """Where the settled bed is cached: in ``cache_dir`` (default :func:`default_cache_dir`),
        named by its :meth:`cache_key`."""
        return Path(cache_dir or default_cache_dir()) / f"bed-{self.cache_key()[:24]}.npz"

    # -- generation ----------------------------------------------------------------------------
    def generate(self, device: str = "cpu", cache_dir: str | os.PathLike | None = None, log: Log | None = None,
                 settle: bool = True, use_cache: bool = True) -> SettledBed:
        """The settled bed: loaded from the cache when a bed with the same :meth:`cache_key`
        exists there, else made by the particle factory on ``device`` and saved.

        ``settle=False`` only inserts every layer (stacked loose columns, nothing run, nothing
        cached) -- for checking a scene quickly."""
        log = log or _quiet
        if not settle:
            return self._fill(device, log, settle=False)
        path = self.cache_path(cache_dir)
        key = self.cache_key()
        if use_cache and path.exists():
            try:
                bed = SettledBed.load(path)
            except BedCacheError as exc:
                log(f"soil bin: cached bed {path} {exc}; settling again and replacing it")
            else:
                if bed.info.get("cache_key") == key:
                    log(f"soil bin: loaded settled bed {path} ({bed.count} particles)")
                    bed.info["loaded_from_cache"] = True
                    return bed
                log(f"soil bin: cached bed {path} was made for another cache key; settling again and replacing it")
        bed = self._fill(device, log, settle=True)
        bed.info["cache_key"] = key
        if use_cache:
            bed.save(path)
            bed.info["cache_path"] = str(path)
            log(f"soil bin: saved settled bed {path}")
        bed.info["loaded_from_cache"] = False
        return bed

    def _layer_count(self, layer: Layer, volume: float) -> int:
        density = self.materials[layer.material].density
        fraction = (layer.compaction.target_bulk_density_kg_per_m3 / density if layer.compaction
                    else self.settle.packing_estimate)
        particle = math.pi / 6.0 * layer.size.mean_cube() * layer.shape.volume_ratio  # mean volume (m^3)
        return max(1, math.ceil(fraction * volume / particle))

    def deposits(self) -> list[list[int]]:
        """Layer indices grouped into deposits, bottom first (see the module docs): adjacent
        layers of the same soil -- equal size distribution, material and particle shape, neither
        compacted -- form one deposit, listed bottom layer first."""
        order = sorted(range(len(self.layers)), key=lambda i: -self.layers[i].depth_range_m[1])
        groups: list[list[int]] = []
        for i in order:
            a = self.layers[i]
            if groups:
                b = self.layers[groups[-1][-1]]
                if (a.compaction is None and b.compaction is None and a.size == b.size and a.material == b.material
                        and a.shape == b.shape):
                    groups[-1].append(i)
                    continue
            groups.append([i])
        return groups

    def _insert(self, layer: Layer, n: int, d: np.ndarray, z0: float, column: float, rng: np.random.Generator,
                q: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, BedBodies]:
        """``n`` particles of ``layer`` of drawn diameters ``d`` (m) in the column from ``z0`` (m),
        clear of the particles (``q``, ``r``) already there: their component centres (m), radii
        (m) and bodies. A body goes in as its bounding sphere about its centre of mass, turned to
        a uniformly random orientation drawn from ``rng`` after the lattice's draws."""
        shape = layer.shape
        centres = insert_spheres_on_lattice(0.5 * d * shape.bounding_ratio, (0.0, 0.0, z0),
                                            (self.length_m, self.width_m, z0 + column), rng, obstacles=(q, r))
        if shape.is_sphere:
            return centres, 0.5 * d, BedBodies.none(n)
        from scipy.spatial.transform import Rotation

        unit = shape.body_template(1.0)  # a template scales with the diameter, its orientation does not
        offsets = unit.offsets - unit.mass_properties(1.0).center_of_mass
        turn = Rotation.random(n, random_state=rng)
        k = len(unit.radii)
        comp = np.stack([centres + turn.apply(offsets[c] * d[:, None]) for c in range(k)], axis=1).reshape(-1, 3)
        radii = (unit.radii[None, :] * d[:, None]).reshape(-1)
        return comp, radii, BedBodies(np.repeat(np.arange(n, dtype=np.int32), k), centres, turn.as_quat())

    def _fill(self, device: str, log: Log, settle: bool) -> SettledBed:
        s = self.settle
        area = self.length_m * self.width_m
        q = np.zeros((0, 3))
        r = np.zeros(0)
        layer_of = np.zeros(0, dtype=np.int32)  # the deposit's bottom layer until tagged by depth
        mat = np.zeros(0, dtype=np.int32)
        bodies = BedBodies.none(0)
        info: dict = {"device": str(device), "deposits": [], "settled": settle}
        t_start = time.perf_counter()
        z_floor = 0.0  # top of what is already there (loose columns stack when not settling)
        groups = self.deposits()
        for group in groups:
            bottom, top = self.layers[group[0]], self.layers[group[-1]]
            z_lo = self.height_m - bottom.depth_range_m[1]
            z_hi = self.height_m - top.depth_range_m[0]
            layer = bottom  # the deposit's soil (all its layers are equal but for name and tag)
            name = "+".join(self.layers[i].name for i in group)
            mat_k = self.soil_materials.index(layer.material)
            dep_info = {"layers": [self.layers[i].name for i in group], "rounds": []}
            missing = self._layer_count(layer, area * (z_hi - z_lo))
            level = z_lo  # fill level reached so far
            bound = layer.shape.bounding_ratio
            for round_ in range(s.max_top_ups + 1):
                rng = np.random.default_rng([self.seed, group[0], round_])
                n = math.ceil(missing * (1.0 + s.overfill))
                d = layer.size.sample(n, rng)
                # sized by the bounding spheres, as the lattice holds them
                column = max(n * math.pi / 6.0 * layer.size.mean_cube() * bound**3 / (s.insertion_packing * area),
                             2.0 * d.max() * bound)
                # a top-up starts at the fill level reached; loose columns (no settling) stack
                z0 = level if settle else max(z_lo, z_floor)
                t0 = time.perf_counter()
                new_q, new_r, new_bodies = self._insert(layer, n, d, z0, column, rng, q, r)
                q = np.concatenate([q, new_q])
                r = np.concatenate([r, new_r])
                bodies = bodies.concatenated(new_bodies)
                layer_of = np.concatenate([layer_of, np.full(len(new_r), group[0], dtype=np.int32)])
                mat = np.concatenate([mat, np.full(len(new_r), mat_k, dtype=np.int32)])
                if bodies.count:  # the engine lays out the free spheres before the bodies
                    first = np.argsort(bodies.body >= 0, kind="stable")
                    q, r, layer_of, mat, bodies = q[first], r[first], layer_of[first], mat[first], bodies.subset(first)
                rinfo = {"inserted": n, "insert_wall_s": time.perf_counter() - t0,
                         "column_top_m": float(new_q[:, 2].max() + new_r.max())}
                log(f"soil bin: deposit '{name}': inserted {n} particles (d {d.min() * 1e3:.3g}-{d.max() * 1e3:.3g} "
                    f"mm{'' if layer.shape.is_sphere else ', ' + layer.shape.template}) in "
                    f"{rinfo['insert_wall_s']:.2f} s")
                if not settle:
                    z_floor = rinfo["column_top_m"]
                    dep_info["rounds"].append(rinfo)
                    break
                q, bodies, contacts, settle_info = self._settle(q, r, mat, layer_of, bodies, device,
                                                                rinfo["column_top_m"] - z_lo, log, name)
                rinfo.update(settle_info)
                if layer.compaction is not None:
                    q, bodies, contacts, cinfo = self._compact(q, r, mat, layer_of, bodies, contacts,
                                                               layer_of == group[0], z_lo, z_hi, device,
                                                               layer.compaction,
                                                               self.materials[layer.material].density, log, name)
                    rinfo["compaction"] = cinfo
                    rinfo["steps"] += cinfo["steps"]
                    rinfo["simulated_s"] += cinfo["simulated_s"]
                # fill level: median over columns of the highest centre, before trimming
                level = self._fill_level(q, r, z_lo)
                keep = bodies.unit_centres(q)[:, 2] <= z_hi  # a body goes or stays whole
                rinfo["trimmed"] = int((~keep).sum())
                rinfo["fill_level_m"] = level
                q, r, layer_of, mat = q[keep], r[keep], layer_of[keep], mat[keep]
                bodies = bodies.subset(keep)
                contacts = contacts.renumbered(np.where(keep, np.cumsum(keep) - 1, -1))
                dep_info["rounds"].append(rinfo)
                gap = z_hi - level
                if gap <= 0.5 * float(np.mean(d)):
                    break
                if round_ == s.max_top_ups:
                    log(f"soil bin: WARNING deposit '{name}' stays {gap * 1e3:.3g} mm below its top after "
                        f"{s.max_top_ups} top-ups")
                    dep_info["underfilled_m"] = gap
                    break
                missing = self._layer_count(layer, area * gap)
                log(f"soil bin: deposit '{name}' settled {gap * 1e3:.3g} mm short of its top: topping up")
            info["deposits"].append(dep_info)
        # layers of one deposit: the layer the settled centre lies in (clamped to the deposit)
        centre_z = bodies.unit_centres(q)[:, 2]
        for group in groups:
            if len(group) > 1:
                mine = layer_of == group[0]
                depth = self.height_m - centre_z[mine]
                bottoms = np.array([self.layers[i].depth_range_m[1] for i in group[::-1]])  # top layer first
                k = np.minimum(np.searchsorted(bottoms, depth, side="left"), len(group) - 1)
                layer_of[mine] = np.asarray(group[::-1])[k]
        tags = np.array([self.layers[i].tag for i in layer_of], dtype=np.int32)
        rounds = [ri for dep in info["deposits"] for ri in dep["rounds"]]
        info["wall_time_s"] = time.perf_counter() - t_start
        info["simulated_time_s"] = sum(ri.get("simulated_s", 0.0) for ri in rounds)
        info["steps"] = sum(ri.get("steps", 0) for ri in rounds)
        info["converged"] = all(ri.get("converged", True) for ri in rounds)
        if bodies.count:
            info["bodies"] = bodies.count
        # store the bed in cell order: the contact kernels then read neighbours near in memory
        order = self._cell_order(q, r, bodies)
        q, r, tags, layer_of, mat = q[order], r[order], tags[order], layer_of[order], mat[order]
        bodies = bodies.subset(order)
        contacts = contacts.renumbered(np.argsort(order)) if settle else BedContacts.none()
        dens = np.array([self.materials[self.soil_materials[k]].density for k in mat])
        vol = self.particle_volumes(r, layer_of, bodies) if bodies.count else None
        q, r = q.astype(np.float32), r.astype(np.float32)  # as saved and as the engine holds them
        report = layer_report(q.astype(np.float64), r.astype(np.float64), dens, tags, self.length_m, self.width_m,
                              self.height_m, self.layers, volumes=vol)
        return SettledBed(positions=q, radii=r, tags=tags,
                          layer_index=layer_of, material_index=mat, material_names=list(self.soil_materials),
                          report=report, info=info, contacts=contacts, body=bodies.body,
                          body_positions=bodies.positions.astype(np.float32),
                          body_rotations=bodies.rotations.astype(np.float32))

    @staticmethod
    def _cell_order(q: np.ndarray, r: np.ndarray, bodies: BedBodies) -> np.ndarray:
        """The particles in Morton order of cells of two largest radii: the free spheres, then the
        bodies (the engine's layout: free spheres first), each body's components together in their
        order, placed by its centre of mass."""
        if not bodies.count:
            return spatial_order(q, 2.0 * float(r.max()))
        body = bodies.body
        starts = np.flatnonzero(np.r_[True, (body[1:] != body[:-1]) | (body[1:] < 0)])
        counts = np.diff(np.r_[starts, len(r)])
        centres = bodies.unit_centres(q)[starts]
        free = body[starts] < 0
        units = np.concatenate([np.flatnonzero(sel)[spatial_order(centres[sel], 2.0 * float(r.max()))]
                                for sel in (free, ~free) if sel.any()])
        first, size = starts[units], counts[units]
        return np.repeat(first - np.cumsum(size) + size, size) + np.arange(int(size.sum()))

    def _fill_level(self, q: np.ndarray, r: np.ndarray, z_lo: float) -> float:
        """Median over a grid of columns (2 max diameters wide) of the highest centre above
        ``z_lo`` (m); empty columns count as ``z_lo``."""
        cell = 4.0 * float(r.max())
        nx = max(1, int(self.length_m / cell))
        ny = max(1, int(self.width_m / cell))
        ix = np.clip((q[:, 0] / self.length_m * nx).astype(int), 0, nx - 1)
        iy = np.clip((q[:, 1] / self.width_m * ny).astype(int), 0, ny - 1)
        top = np.full(nx * ny, z_lo)
        np.maximum.at(top, ix * ny + iy, q[:, 2])
        return float(np.median(top))

    def _run(self, builder: ModelBuilder, device: str, t_min: float, log: Log, what: str,
             bodies: BedBodies) -> tuple[np.ndarray, BedBodies, BedContacts, dict]:
        """Settle a model until at rest; returns the particle centres (m), the bodies moved as
        they settled (``bodies`` those of the model's particles), their contacts and what
        happened."""
        s = self.settle
        model: Model = builder.finalize(device)
        frac = s.time_step_fraction
        solver = Solver(model, max_rayleigh_fraction=max(0.4, frac), velocity_damping=s.velocity_damping_per_s)
        state = model.state()
        dt = min(frac * model.rayleigh_time_step, solver.max_time_step)
        at_rest = KineticEnergyStop(model, every=steps_per_interval(s.check_interval_s, dt),
                                    threshold=s.kinetic_energy_threshold_J_per_kg,
                                    min_time=max(t_min, s.min_time_s), max_time=s.max_time_s)
        t0 = time.perf_counter()
        run_loop(solver, state, dt, [at_rest])
        wall = time.perf_counter() - t0
        ke, converged = at_rest.kinetic_energy, at_rest.converged
        log(f"soil bin: {what}: {model.particle_count} particles, {state.step_count} steps of {dt:.3g} s "
            f"({state.time:.3g} s simulated) in {wall:.1f} s; kinetic energy {ke:.2g} J/kg"
            + ("" if converged else f" -- NOT below {s.kinetic_energy_threshold_J_per_kg:g} J/kg by "
                                    f"settle.max_time_s = {s.max_time_s:g} s"))
        q = state.particle_q.numpy().astype(np.float64)
        if bodies.count:
            bodies = BedBodies(bodies.body, state.body_q.numpy().astype(np.float64),
                               state.body_rot.numpy().astype(np.float64))
        contacts = BedContacts.from_state(state, model.plane_count)
        return q, bodies, contacts, {"steps": state.step_count, "simulated_s": state.time, "settle_wall_s": wall,
                             "dt_s": dt, "kinetic_energy_J_per_kg": ke, "converged": converged,
                             "particles": model.particle_count, "contacts": len(contacts.particle)}

    def _settle(self, q, r, mat, layer_of, bodies, device, fall_height, log,
                name) -> tuple[np.ndarray, BedBodies, BedContacts, dict]:
        g = float(np.linalg.norm(self.gravity)) or 9.81
        t_fall = math.sqrt(2.0 * max(fall_height, 0.0) / g)  # before it the bed is not yet at rest
        b = self.builder(particles=(q, r, np.zeros(len(r), np.int32), mat), bodies=(bodies, layer_of))
        return self._run(b, device, 1.2 * t_fall, log, f"settle '{name}'", bodies)

    def _compact(self, q, r, mat, layer_of, bodies, contacts, fresh, z_lo, z_hi, device, comp: Compaction, density,
                 log, name):
        """Press the fresh layer with a plate until its bulk density -- as the report will count
        it: mass of the centres in [z_lo, top] over the volume below top, top = the layer's top
        or its fill level if lower -- is within ``comp.tolerance`` of the target; each press goes
        deeper by the density still missing (a frictional bed springs back)."""
        area = self.length_m * self.width_m
        vol = self.particle_volumes(r, layer_of, bodies)
        m_new = float(np.sum(vol[fresh]) * density)
        rho_t = comp.target_bulk_density_kg_per_m3
        r_mean = float(np.mean(r[fresh]))
        # the plate rests on the particle tops: half a diameter above the centres' fill height
        z_plate = z_lo + m_new / (rho_t * area) + r_mean
        presses = []
        for k in range(comp.max_presses):
            top = float(np.max(q[:, 2] + r))
            if top <= z_plate:
                log(f"soil bin: compaction of '{name}': the layer is already below the plate's target height")
                break
            z_start = top + 0.002
            v = comp.plate_speed_m_per_s
            t_down = (z_start - z_plate) / v
            t_up = t_down + comp.hold_time_s
            lift = 6.0 * float(r.max())
            b = self.builder(particles=(q, r, np.zeros(len(r), np.int32), mat), bodies=(bodies, layer_of))
            margin = 0.05 * max(self.length_m, self.width_m)
            verts, idx = _box_mesh((-margin, -margin, 0.0), (self.length_m + margin, self.width_m + margin, 0.01))
            b.add_mesh(verts, idx, self.wall_material, position=(0.0, 0.0, z_start), name="compaction plate",
                       motion=[MotionSegment(0.0, (0.0, 0.0, -v)), MotionSegment(t_down),
                               MotionSegment(t_up, (0.0, 0.0, v)), MotionSegment(t_up + lift / v)])
            q, bodies, contacts, info = self._run(b, device, t_up + lift / v, log, f"compact '{name}' (press {k + 1})",
                                                  bodies)
            top_c = min(z_hi, self._fill_level(q[fresh], r[fresh], z_lo))
            inside = (q[:, 2] >= z_lo) & (q[:, 2] <= top_c)
            rho = float(np.sum(vol[inside])) * density / (area * max(top_c - z_lo, 1e-12))
            info.update(plate_height_m=z_plate, bulk_density_kg_per_m3=rho)
            presses.append(info)
            log(f"soil bin: compaction of '{name}': plate to {z_plate * 1e3:.4g} mm, bulk density {rho:.4g} "
                f"kg/m^3 (target {rho_t:.4g})")
            if rho >= rho_t * (1.0 - comp.tolerance):
                break
            if k == comp.max_presses - 1:
                log(f"soil bin: WARNING compaction of '{name}' reached {rho:.4g} kg/m^3 of {rho_t:.4g} after "
                    f"{comp.max_presses} presses (raise compaction.max_presses or lower the target)")
            z_plate = z_lo + (z_plate - z_lo) * rho / rho_t
        return q, bodies, contacts, {"presses": presses, "steps": sum(p["steps"] for p in presses),
                             "simulated_s": sum(p["simulated_s"] for p in presses)}


def _layer_record(layer: Layer) -> dict:
    """A layer as its cache key records it: a sphere layer as ``template = "sphere"`` (the form
    beds of spheres were cached under, so those caches stay valid), else with its whole shape."""
    record = dataclasses.asdict(layer)
    shape = record.pop("shape")
    record["template"] = shape["template"]
    if not layer.shape.is_sphere:
        record["shape"] = shape
    return record


def check_layers(layers: Sequence[Layer], height: float, materials: dict | None = None, key: str = "layers") -> None:
    """Layers must tile 0 .. ``height`` (m) from the top without gaps or overlaps, with unique
    tags and names, and (given ``materials``) known materials."""
    if not layers:
        raise ConfigError(f"{key}: at least one layer is needed")
    order = sorted(range(len(layers)), key=lambda i: layers[i].depth_range_m[0])
    expected = 0.0
    tol = 1e-9 + 1e-9 * height
    for i in order:
        top, bottom = layers[i].depth_range_m
        k = join(join(key, i), "depth_range_m")
        if abs(top - expected) > tol:
            what = "the bed surface (0 m)" if expected == 0.0 else f"where the layer above ends ({expected:g} m)"
            raise ConfigError(f"{k} = {layers[i].depth_range_m!r} m: its top must be {what}; layers must tile "
                              f"0 .. bin.height_m = {height:g} m without gaps or overlaps")
        if bottom > height + tol:
            raise ConfigError(f"{k} = {layers[i].depth_range_m!r} m: deeper than the bin; depths must be in "
                              f"[0, {height:g}] m (bin.height_m)")
        expected = bottom
    if abs(expected - height) > tol:
        raise ConfigError(f"{join(join(key, order[-1]), 'depth_range_m')} = {layers[order[-1]].depth_range_m!r} m: "
                          f"the deepest layer must reach the floor, bin.height_m = {height:g} m")
    seen: dict = {}
    for i, layer in enumerate(layers):
        for attr in ("tag", "name"):
            v = getattr(layer, attr)
            if (attr, v) in seen:
                raise ConfigError(f"{join(join(key, i), attr)} = {v!r}: already used by {key}.{seen[(attr, v)]}; "
                                  f"each layer needs its own {attr}")
            seen[(attr, v)] = i
        if materials is not None and layer.material not in materials:
            raise ConfigError(f"{join(join(key, i), 'material')} = {layer.material!r}: unknown, defined are "
                              f"{sorted(materials)}")
