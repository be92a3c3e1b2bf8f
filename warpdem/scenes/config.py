"""Scene configuration: the schema of a scene file and how a file becomes a validated spec.

A scene file (TOML) describes one paper experiment; :class:`SceneSpec` (with the settings of
:mod:`~warpdem.scenes.soil_bin`) is its schema and :func:`scene_spec` validates a table
against it. What the experiment builds from a spec is :mod:`warpdem.scenes.experiment`.

Validation: unknown keys, wrong types and out-of-range values raise
:class:`~warpdem.errors.ConfigError` naming the file, the dotted key (``layers.1.depth_range_m``,
spelled as an override), the value and the allowed range; ``scenes/README.md`` lists every key
(:func:`keys_markdown`).

Presets, overrides, sweeps
--------------------------
* ``[presets.NAME]`` tables hold dotted-key settings (e.g. the reduced ``cpu`` and ``smoke``
  sizes); ``preset = "NAME"`` (in the file or as an override) applies one.
* overrides ``"dotted.key=value"`` (value parsed as TOML) are applied after the preset and before
  validation; a numeric part indexes a list (``openers.1.lateral_offset_m=0.1``)
  (:func:`apply_preset_and_overrides`).
* ``extends = "other.toml"`` takes another scene file as the base (tables merge, arrays and
  values replace) -- the layouts of one paper share their bin this way (:func:`read_scene_file`).
* ``[sweep]`` lists values of dotted keys (``mode`` ``one_at_a_time`` around the file's values,
  or the full ``grid``); :func:`sweep_cases` expands it (the paper's factor levels).
"""
from __future__ import annotations

import copy
import dataclasses
import itertools
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from ..io.beds import BED_FORMATS
from ..materials import (
    CONTACT_LAWS,
    CONVENTION_CHOICES,
    CONVENTIONS,
    DENSITY,
    JKR_RELEASES,
    LAW_PARAMETERS,
    POISSON_RATIO,
    RESTITUTION,
    RESTITUTION_MODELS,
    ROLLING_FRICTION,
    ROLLING_RESISTANCE_MODELS,
    SHEAR_MODULUS,
    STATIC_FRICTION,
    YOUNGS_MODULUS,
    Conventions,
    Interaction,
    Material,
)
from ..params import DIMENSIONLESS, parameter_of, parameters
from .opener_shapes import OPENER_TYPES, opener_keys_markdown
from .schema import (
    MAX_NESTING,
    REQUIRED,
    check_nesting,
    flatten,
    from_dict,
    join,
    parse_override,
    schema_table,
    set_dotted,
    setting,
    tomllib,
)
from .soil_bin import BOND_PAIR_KEYS, Bonding, Layer, SettleSettings

__all__ = [
    "ENTRY_MODES",
    "EXPERIMENT_KEY",
    "LAW_KEYS",
    "OPENER_TYPES",
    "SUPPORTED_LAWS",
    "AnalysisSpec",
    "BinSpec",
    "ConventionsSpec",
    "InteractionSpec",
    "MaterialSpec",
    "OpenerSpec",
    "OpenerUnitSpec",
    "OutputSpec",
    "ParticleTypeSpec",
    "RunSpec",
    "SceneSpec",
    "SeedZoneSpec",
    "SweepSpec",
    "apply_preset_and_overrides",
    "check_interactions",
    "keys_markdown",
    "merge_tables",
    "read_scene_file",
    "scene_spec",
    "sweep_cases",
]

SUPPORTED_LAWS = tuple(CONTACT_LAWS)
"""Contact laws scene files may switch on (``interactions.N.law``): every law of the engine
(:data:`warpdem.materials.CONTACT_LAWS`), each with its parameters as keys of
:class:`InteractionSpec` (:data:`LAW_KEYS`; docs/physics.md)."""


def _unit_suffix(unit: str) -> str:
    """A unit as a key's suffix: ``"J/m^2"`` -> ``"_J_per_m2"``, dimensionless -> ``""``."""
    if unit == DIMENSIONLESS:
        return ""
    return "_" + unit.replace("/", "_per_").replace("^", "")


LAW_KEYS: dict[str, tuple[str, str]] = {
    name + _unit_suffix(spec.unit): (law, name) for law, specs in LAW_PARAMETERS.items() for name, spec in specs.items()
}
"""Scene key of each law parameter (its engine name with the unit's suffix) -> (law, engine
name in :data:`warpdem.materials.LAW_PARAMETERS`); :class:`InteractionSpec` declares one field
for each, by that parameter's declaration."""

ENTRY_MODES = ("inclined", "vertical", "horizontal")

EXPERIMENT_KEY = "experiment"
"""The top-level key of a scene file that names a calibration experiment
(:mod:`warpdem.scenes.calibration`); a file without it is a soil-bin tool pass (:class:`SceneSpec`)."""


@dataclass(frozen=True, kw_only=True)
class MaterialSpec:
    """Bulk material: particle (solid) density, Poisson's ratio and one elastic modulus."""

    density_kg_per_m3: float = DENSITY.field()
    poisson_ratio: float = POISSON_RATIO.field()
    shear_modulus_Pa: float | None = SHEAR_MODULUS.field()
    youngs_modulus_Pa: float | None = YOUNGS_MODULUS.field()

    def check(self, key: str) -> None:
        """Check that exactly one elastic modulus is given, else raise :class:`ConfigError` naming
        ``key``."""
        if (self.shear_modulus_Pa is None) == (self.youngs_modulus_Pa is None):
            raise ConfigError(f"{key}: give exactly one of shear_modulus_Pa and youngs_modulus_Pa")

    def material(self, name: str) -> Material:
        """The engine's :class:`~warpdem.materials.Material` of this specification, named ``name``."""
        return Material(name, density=self.density_kg_per_m3, poisson_ratio=self.poisson_ratio,
                        shear_modulus=self.shear_modulus_Pa, youngs_modulus=self.youngs_modulus_Pa)


def _law_key(key: str) -> Any:
    """The field of :class:`InteractionSpec` for scene key ``key`` of :data:`LAW_KEYS`: the law
    parameter's own declaration, unset by default."""
    law, name = LAW_KEYS[key]
    return LAW_PARAMETERS[law][name].field(None)


def _bond_key(key: str) -> Any:
    """The field of :class:`InteractionSpec` for a soil pair's own bond parameter ``key`` of
    :data:`~warpdem.scenes.soil_bin.BOND_PAIR_KEYS`: :class:`Bonding`'s declaration, unset by
    default."""
    p = parameters(Bonding)[key]
    return dataclasses.replace(p, doc=f"{p.doc} of this soil pair (unset: bonding.{key})").field(None)


@dataclass(frozen=True, kw_only=True)
class InteractionSpec:
    """One material pair. ``rolling_friction`` is EDEM's rolling friction coefficient -- what the
    Chinese EDEM papers (seeds 000-002) call the "dynamic friction" coefficient. ``law``: any law
    of the engine, with its parameters (:data:`LAW_KEYS`): ``jkr`` with
    ``surface_energy_J_per_m2`` (EDEM's surface energy), ``hysteretic_spring`` with
    ``loading_stiffness_N_per_m`` and optionally ``cohesion_energy_density_J_per_m3`` and
    ``tangential_stiffness_ratio`` (docs/physics.md). ``rolling_resistance``,
    ``rolling_resists_twist``, ``jkr_release`` and ``tensile_normal_force`` override the scene's
    ``conventions`` for this pair. ``bond_normal_stiffness_N_per_m3``, ... (the keys of
    :data:`~warpdem.scenes.soil_bin.BOND_PAIR_KEYS` with ``bond_``) are this soil pair's own bond
    parameters where ``bonding.enabled`` (unset: ``[bonding]``'s), e.g. one set per moisture."""

    materials: list[str] = setting(REQUIRED, length=2, doc="the two materials of the pair (names under [materials])")
    restitution: float = RESTITUTION.field(REQUIRED)
    static_friction: float = STATIC_FRICTION.field(REQUIRED)
    rolling_friction: float = ROLLING_FRICTION.field(0.0)
    law: str = setting("hertz_mindlin", choices=SUPPORTED_LAWS, doc="contact law")
    surface_energy_J_per_m2: float | None = _law_key("surface_energy_J_per_m2")
    loading_stiffness_N_per_m: float | None = _law_key("loading_stiffness_N_per_m")
    cohesion_energy_density_J_per_m3: float | None = _law_key("cohesion_energy_density_J_per_m3")
    tangential_stiffness_ratio: float | None = _law_key("tangential_stiffness_ratio")
    rolling_resistance: str | None = setting(None, choices=ROLLING_RESISTANCE_MODELS,
                                             doc="this pair's rolling-resistance form (unset: the scene's "
                                                 "conventions)")
    rolling_resists_twist: bool | None = setting(None, doc="this pair's rolling resistance also acts on a twist "
                                                           "about the normal (unset: the scene's conventions)")
    jkr_release: str | None = setting(None, choices=JKR_RELEASES,
                                      doc="where this pair's JKR contact lets go (unset: the scene's conventions)")
    tensile_normal_force: bool | None = setting(None, doc="this pair's Hertz-Mindlin normal force may go tensile "
                                                          "(unset: the scene's conventions)")
    bond_normal_stiffness_N_per_m3: float | None = _bond_key("normal_stiffness_N_per_m3")
    bond_shear_stiffness_N_per_m3: float | None = _bond_key("shear_stiffness_N_per_m3")
    bond_critical_normal_stress_Pa: float | None = _bond_key("critical_normal_stress_Pa")
    bond_critical_shear_stress_Pa: float | None = _bond_key("critical_shear_stress_Pa")

    @property
    def bond_parameters(self) -> dict[str, float | None]:
        """This pair's own bond parameters by :class:`Bonding` key (None where unset)."""
        return {k: getattr(self, f"bond_{k}") for k in BOND_PAIR_KEYS}

    def check(self, key: str) -> None:
        """Check that each law parameter is given only for its law, and every one the law needs is
        given, else raise :class:`ConfigError` naming the key."""
        for k, (law, name) in LAW_KEYS.items():
            value = getattr(self, k)
            if self.law == law and value is None and LAW_PARAMETERS[law][name].required:
                raise ConfigError(f"{join(key, k)}: law {law!r} needs it ({LAW_PARAMETERS[law][name].unit})")
            if self.law != law and value is not None:
                raise ConfigError(f"{join(key, k)} = {value!r}: only used by law {law!r} (law is {self.law!r})")

    def interaction(self, conventions: Conventions) -> Interaction:
        """The engine's :class:`~warpdem.materials.Interaction` of this pair under the scene's
        ``conventions``, each of its choices set explicitly (this pair's override, else the
        scene's), so that any model built from it runs them."""
        params = {name: getattr(self, k) for k, (law, name) in LAW_KEYS.items()
                  if law == self.law and getattr(self, k) is not None}
        choices = {name: getattr(self, name) if getattr(self, name) is not None else getattr(conventions, name)
                   for name in CONVENTION_CHOICES}
        return Interaction(self.restitution, self.static_friction, self.rolling_friction, self.law, params, **choices)


@dataclass(frozen=True, kw_only=True)
class ParticleTypeSpec:
    """What the particles of one type of a LIGGGHTS dump or an EDEM file become
    (``bin.initial_particles_types.<type>``)."""

    tag: int = setting(REQUIRED, unit=DIMENSIONLESS, low=0, high=2**31 - 1,
                       doc="layer tag of the particles of this type")
    material: str | None = setting(None, doc="their material (unset: that of the layer with the tag, else of the "
                                             "layer their centre lies in)")


@dataclass(frozen=True, kw_only=True)
class BinSpec:
    """The soil bin at paper size (the scene's ``scale`` multiplies length and width).

    ``initial_particles`` takes the bed from a file (:mod:`warpdem.scenes.loaded_bed`, formats
    in :mod:`warpdem.io.beds`) instead of the particle factory; the ``initial_particles_*`` keys
    and ``settle_loaded`` say how it is read and used."""

    length_m: float = setting(REQUIRED, unit="m", low=0.0, high=50.0, low_open=True,
                              doc="inside length along x, the direction of travel")
    width_m: float = setting(REQUIRED, unit="m", low=0.0, high=20.0, low_open=True, doc="inside width across y")
    height_m: float = setting(REQUIRED, unit="m", low=0.0, high=5.0, low_open=True, doc="settled bed depth")
    wall_material: str = setting("steel", doc="floor and side walls (planes)")
    initial_particles: str | None = setting(None, doc="bed file to take the particles from instead of the "
                                                      "particle factory (path relative to the scene file)")
    initial_particles_format: str | None = setting(None, choices=BED_FORMATS,
                                                   doc="format of the bed file (unset: from its extension: .csv, "
                                                       ".dump/.lammpstrj/.liggghts, .h5)")
    initial_particles_units: str = setting("m", choices=("m", "mm"),
                                           doc="length unit of a LIGGGHTS dump and of EDEM columns that state none")
    initial_particles_offset_m: list[float] = setting([0.0, 0.0, 0.0], unit="m", low=-50.0, high=50.0, length=3,
                                                      doc="added to every particle centre, after the rotation")
    initial_particles_rotation_deg: float = setting(0.0, unit="deg", low=-360.0, high=360.0,
                                                    doc="turn of the file's particles about the z axis through the "
                                                        "origin, before the offset")
    initial_particles_frame: int = setting(-1, unit=DIMENSIONLESS, low=-(2**31), high=2**31 - 1,
                                           doc="snapshot of a dump or frame of a results file (negative: from the "
                                               "end)")
    initial_particles_types: dict[str, ParticleTypeSpec] = setting({}, doc="LIGGGHTS/EDEM particle type -> its tag "
                                                                          "and material")
    settle_loaded: bool = setting(False, doc="settle the loaded bed further under gravity (true), or start the pass "
                                             "from it as it is (false)")

    def check(self, key: str) -> None:
        """Check that the ``initial_particles_*`` keys and ``settle_loaded`` are given only with
        ``initial_particles``, else raise :class:`ConfigError` naming the key."""
        if self.initial_particles is not None:
            if not self.initial_particles.strip():
                raise ConfigError(f"{join(key, 'initial_particles')} = '': must name a bed file")
            return
        for f in dataclasses.fields(self):
            if (f.name.startswith("initial_particles_") or f.name == "settle_loaded") \
                    and getattr(self, f.name) != parameter_of(f).default:
                raise ConfigError(f"{join(key, f.name)} = {getattr(self, f.name)!r}: only used with "
                                  f"{join(key, 'initial_particles')} (a bed file)")


@dataclass(frozen=True, kw_only=True)
class OutputSpec:
    """Outputs a run writes besides the ones it always writes (``warpdem run`` flags add to them)."""

    vtk: bool = setting(False, doc="write a VTK time series for ParaView (vtk/series.pvd; needs meshio), as --vtk")


@dataclass(frozen=True, kw_only=True)
class OpenerSpec:
    """The tool carrier: the opener shape shared by every unit and the motion of them all.

    Motion (``entry``): ``inclined`` -- from ``start_clearance_m`` above the surface the tips move
    down at ``entry_speed_m_per_s`` while travelling at ``speed_m_per_s``, until at ``depth_m``;
    ``vertical`` -- straight down first, then travel; ``horizontal`` -- the tips start at working
    depth at ``start_x_m`` (outside the bin, x < 0, EDEM style) and drive in. The pass ends when
    the front-most tip is ``stop_before_wall_m`` from the far wall. ``shape`` holds the opener
    parameters of ``type`` (:mod:`warpdem.scenes.openers`; lengths with ``_m``, angles ``_deg``;
    ``mesh``: ``path``, ``unit_scale``, ``rotation_deg``, ``translation_m``, tip at the origin
    after that transform).
    """

    type: str = setting(REQUIRED, choices=OPENER_TYPES, doc="opener geometry, the kind of the shape table")
    shape: dict[str, Any] = setting({}, doc="opener parameters of type (lengths _m, angles _deg; unset: "
                                           "the type's defaults)")
    material: str = setting("steel", doc="material of the opener surfaces")
    depth_m: float = setting(REQUIRED, unit="m", low=0.0, low_open=True, doc="working depth of the tip")
    speed_m_per_s: float = setting(REQUIRED, unit="m/s", low=0.0, high=20.0, low_open=True,
                                   doc="forward (travel) speed along x")
    entry: str = setting("inclined", choices=ENTRY_MODES, doc="how the tips reach working depth")
    entry_speed_m_per_s: float = setting(0.2, unit="m/s", low=0.0, high=20.0, low_open=True,
                                         doc="vertical speed while entering (inclined, vertical)")
    start_x_m: float = setting(0.05, unit="m", low=-10.0, high=10.0,
                               doc="x of the reference tip at t = 0 (from the front wall)")
    start_clearance_m: float = setting(0.005, unit="m", low=0.0, doc="tip above the surface at t = 0")
    stop_before_wall_m: float = setting(0.05, unit="m", low=0.0, doc="front-most tip's final gap to the far wall")


@dataclass(frozen=True, kw_only=True)
class OpenerUnitSpec:
    """One opener on the carrier: a name, its offset from the reference tip (lateral from the
    bin's centreline, or from the y = 0 wall with ``y_reference = "wall"``; longitudinal,
    negative = behind) and optional ``type``/``shape`` overrides (``shape`` keys are merged over
    the carrier's when the type is the same)."""

    name: str = setting(REQUIRED, doc="label of the unit (its tool in the model and records)")
    type: str | None = setting(None, choices=OPENER_TYPES, doc="opener geometry of this unit (unset: the "
                                                                "carrier's opener.type)")
    shape: dict[str, Any] = setting({}, doc="opener parameters of this unit, merged over opener.shape when "
                                           "the type is the same")
    lateral_offset_m: float = setting(0.0, unit="m", low=-10.0, high=10.0,
                                      doc="y of the tip from the reference line (y_reference)")
    longitudinal_offset_m: float = setting(0.0, unit="m", low=-10.0, high=10.0,
                                           doc="x of the tip from the reference tip (negative: behind)")
    y_reference: str = setting("center", choices=("center", "wall"),
                               doc="lateral_offset_m from the bin's centreline or from the y = 0 wall")


@dataclass(frozen=True, kw_only=True)
class RunSpec:
    """The tool pass: dt = ``time_step_fraction`` x Rayleigh step unless ``time_step_s`` is
    given (e.g. seed 000's 5e-5 s); tool forces averaged over ``record_interval_s``."""

    time_step_fraction: float = setting(0.3, unit=DIMENSIONLESS, low=0.0, high=0.4, low_open=True,
                                        doc="pass dt / Rayleigh time step of the smallest particle (shortened where "
                                            "multi-sphere bodies touch)")
    time_step_s: float | None = setting(None, unit="s", low=0.0, low_open=True,
                                        doc="pass time step dt (overrides time_step_fraction; at most 0.4 "
                                            "x Rayleigh time step)")
    record_interval_s: float = setting(1e-3, unit="s", low=0.0, low_open=True,
                                       doc="interval over which tool forces and torques are averaged")
    pair_forces: str = setting("once", choices=("once", "gather"),
                               doc="once: each pair once, the partner's force by atomics (on a GPU two runs then "
                                   "agree to rounding only); gather: every pair twice, no atomics (a GPU run "
                                   "repeats bit for bit, slower)")


@dataclass(frozen=True, kw_only=True)
class SeedZoneSpec:
    """Seed zone of seed 003's layer mixing: |y - y_center| <= half_width_m, depth (below the
    nominal surface) from ``depth_top_m`` to ``depth_bottom_m``."""

    half_width_m: float = setting(REQUIRED, unit="m", low=0.0, low_open=True,
                                  doc="half-width across y, centred on the first opener's furrow")
    depth_top_m: float = setting(REQUIRED, unit="m", low=0.0, high=5.0,
                                 doc="top of the zone, below the nominal bed surface")
    depth_bottom_m: float = setting(REQUIRED, unit="m", low=0.0, high=5.0,
                                    doc="bottom of the zone, below the nominal bed surface")

    def check(self, key: str) -> None:
        """Check that the zone's bottom lies below its top, else raise :class:`ConfigError` naming
        the key."""
        if not self.depth_bottom_m > self.depth_top_m:
            raise ConfigError(f"{join(key, 'depth_bottom_m')} = {self.depth_bottom_m!r} m: must exceed depth_top_m = "
                              f"{self.depth_top_m!r} m")


@dataclass(frozen=True, kw_only=True)
class AnalysisSpec:
    """Inputs of :func:`warpdem.analysis.compute_all` the paper fixes (None: derived)."""

    half_width_m: float | None = setting(None, unit="m", low=0.0, low_open=True,
                                         doc="profile half-width across the first furrow")
    bin_width_m: float | None = setting(None, unit="m", low=0.0, low_open=True, doc="lateral profile bin")
    cell_width_m: float | None = setting(None, unit="m", low=0.0, low_open=True, doc="voidage grid cell (003)")
    row_spacing_m: float | None = setting(None, unit="m", low=0.0, low_open=True, doc="row spacing d (001 Eq. 2)")
    seed_zone: SeedZoneSpec | None = setting(None)


@dataclass(frozen=True, kw_only=True)
class SweepSpec:
    """Factor levels: ``values`` maps dotted keys to lists; ``one_at_a_time`` varies one key at a
    time around the file's values (plus the base case), ``grid`` runs every combination."""

    values: dict[str, list[Any]] = setting(REQUIRED, doc="dotted key -> its factor levels (values)")
    mode: str = setting("one_at_a_time", choices=("one_at_a_time", "grid"),
                        doc="one key at a time around the file's values, or every combination")

    def check(self, key: str) -> None:
        """Check that the sweep varies at least one key, each through at least one value, else
        raise :class:`ConfigError` naming the key."""
        if not self.values:
            raise ConfigError(f"{join(key, 'values')}: give at least one dotted key with a list of values")
        for k, v in self.values.items():
            if not v:
                raise ConfigError(f"{join(key, 'values')}.{k}: must list at least one value")


def check_interactions(materials: dict[str, MaterialSpec],
                       interactions: Sequence[InteractionSpec]) -> dict[tuple[str, str], int]:
    """Check that every material an interaction names is one of ``materials`` and that no
    material pair is set twice, else raise :class:`ConfigError` naming the key
    (``interactions.N.materials``). Returns the index of each pair's interaction, keyed by the
    pair's sorted material names."""
    for i, it in enumerate(interactions):
        for j, m in enumerate(it.materials):
            if m not in materials:
                raise ConfigError(f"interactions.{i}.materials.{j} = {m!r}: unknown material, defined are "
                                  f"{sorted(materials)}")
    pairs: dict = {}
    for i, it in enumerate(interactions):
        p = tuple(sorted(it.materials))
        if p in pairs:
            raise ConfigError(f"interactions.{i}.materials = {it.materials!r}: already set by "
                              f"interactions.{pairs[p]}")
        pairs[p] = i
    return pairs


@dataclass(frozen=True, kw_only=True)
class ConventionsSpec:
    """The contact-model conventions of a scene file (every kind of scene has them): one switch,
    ``conventions``, and the damping model, which may differ from the conventions'."""

    conventions: str = setting("warpdem", choices=tuple(CONVENTIONS),
                               doc="contact-model conventions: warpdem (momentum-conserving rolling resistance, also "
                                   "on twist; JKR held to its fold; no Hertz-Mindlin tension; exact restitution) or "
                                   "edem (EDEM's definitions of each, docs/physics.md)")
    restitution_model: str | None = setting(None, choices=RESTITUTION_MODELS,
                                            doc="damping from restitution: exact (Hertz impact solved) or edem "
                                                "(EDEM's spring-dashpot formula, docs/physics.md); unset: the "
                                                "conventions'")

    @property
    def contact_conventions(self) -> Conventions:
        """The :class:`~warpdem.materials.Conventions` of ``conventions``, with
        ``restitution_model`` where it is given."""
        c = CONVENTIONS[self.conventions]
        return c if self.restitution_model is None else dataclasses.replace(c, restitution_model=self.restitution_model)


@dataclass(frozen=True, kw_only=True)
class SceneSpec(ConventionsSpec):
    """A whole scene file. ``scale`` (0, 1] multiplies the bin's length and width;
    ``particle_scale`` multiplies every particle diameter (coarse graining)."""

    name: str = setting(REQUIRED, doc="scene name, labels the outputs")
    description: str = setting("", doc="free text: what the scene models")
    reference: str = setting("", doc="paper and table the scene reproduces")
    seed: int = setting(0, unit=DIMENSIONLESS, low=0, high=2**63 - 1, doc="random seed of the particle factory")
    scale: float = setting(1.0, unit=DIMENSIONLESS, low=0.0, high=1.0, low_open=True,
                           doc="factor on the bin's length and width (reduced plan; height and particles kept)")
    particle_scale: float = setting(1.0, unit=DIMENSIONLESS, low=0.25, high=10.0,
                                    doc="factor on every particle diameter (coarse graining)")
    soil_material: str = setting("soil", doc="material of layers that name none")
    gravity_m_per_s2: list[float] = setting([0.0, 0.0, -9.81], unit="m/s^2", low=-100.0, high=100.0, length=3,
                                            doc="gravitational acceleration (x, y, z)")
    bin: BinSpec = setting(REQUIRED)
    layers: list[Layer] = setting(REQUIRED)
    materials: dict[str, MaterialSpec] = setting(REQUIRED)
    interactions: list[InteractionSpec] = setting(REQUIRED)
    bonding: Bonding = setting(Bonding())
    settle: SettleSettings = setting(SettleSettings())
    run: RunSpec = setting(RunSpec())
    opener: OpenerSpec = setting(REQUIRED)
    openers: list[OpenerUnitSpec] = setting([])
    analysis: AnalysisSpec = setting(AnalysisSpec())
    output: OutputSpec = setting(OutputSpec())
    sweep: SweepSpec | None = setting(None)
    applied_preset: str = setting("", doc="record: the preset that was applied")
    case: str = setting("", doc="record: the sweep case")

    def check(self, key: str) -> None:
        """Check the cross references -- every material named is defined, no material pair is set
        twice, no opener name is used twice -- else raise :class:`ConfigError` naming the key."""
        pairs = check_interactions(self.materials, self.interactions)
        for k, m in (("soil_material", self.soil_material), ("bin.wall_material", self.bin.wall_material),
                     ("opener.material", self.opener.material)):
            if m not in self.materials:
                raise ConfigError(f"{k} = {m!r}: unknown material, defined are {sorted(self.materials)}")
        for t, ts in self.bin.initial_particles_types.items():
            if ts.material is not None and ts.material not in self.materials:
                raise ConfigError(f"bin.initial_particles_types.{t}.material = {ts.material!r}: unknown material, "
                                  f"defined are {sorted(self.materials)}")
        if self.bin.initial_particles is not None and self.particle_scale != 1.0:
            raise ConfigError(f"particle_scale = {self.particle_scale!r}: must be 1 with bin.initial_particles (the "
                              f"file gives the particles' sizes)")
        names = [u.name for u in self.openers]
        for i, n in enumerate(names):
            if names.index(n) != i:
                raise ConfigError(f"openers.{i}.name = {n!r}: already used by openers.{names.index(n)}")
        if self.bonding.enabled:
            self._check_bond_parameters(pairs)

    def _check_bond_parameters(self, pairs: dict) -> None:
        """Every pair of the layers' soils must get every bond parameter, from ``[bonding]`` or
        its own interaction (``pairs``: sorted materials -> interaction index)."""
        soils = sorted({layer.material or self.soil_material for layer in self.layers})
        for i, a in enumerate(soils):
            for b in soils[i:]:
                k = pairs.get(tuple(sorted((a, b))))
                own = self.interactions[k].bond_parameters if k is not None else {}
                missing = self.bonding.missing(own)
                if missing:
                    where = (f"interactions.{k}.bond_{missing[0]}" if k is not None
                             else f"bond_{missing[0]} in an [[interactions]] entry for the pair")
                    raise ConfigError(f"bonding.{missing[0]}: bonding.enabled = true needs it for the soil pair "
                                      f"[{a!r}, {b!r}], or {where}")


# --------------------------------------------------------------------------------------------
# loading
# --------------------------------------------------------------------------------------------


def scene_spec(data: dict, source: str) -> SceneSpec:
    """``data`` validated as a :class:`SceneSpec`; errors name ``source`` and the key."""
    try:
        return from_dict(SceneSpec, data)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def apply_preset_and_overrides(data: dict, source: str, overrides: Sequence[str]) -> dict:
    """A copy of the scene table ``data`` with its ``[presets]`` removed, the preset named by
    ``preset`` (in the table or an override) applied and recorded as ``applied_preset``, and
    then the ``"dotted.key=value"`` ``overrides``; errors name ``source``."""
    data = copy.deepcopy(data)
    try:
        parsed = [parse_override(o) for o in overrides]
        presets = data.pop("presets", {}) or {}
        preset = data.pop("preset", None)
        for k, v in parsed:
            if k == "preset":
                preset = v
        if not isinstance(presets, dict) or not all(isinstance(p, dict) for p in presets.values()):
            raise ConfigError("presets: must be tables of settings ([presets.NAME])")
        if preset is not None:
            if preset not in presets:
                raise ConfigError(f"preset = {preset!r}: must be one of {sorted(presets) or 'none (no [presets])'}")
            for k, v in flatten(presets[preset]):
                set_dotted(data, k, v)
            data["applied_preset"] = preset
        for k, v in parsed:
            if k != "preset":
                set_dotted(data, k, v)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    return data


def merge_tables(base: dict, top: dict) -> dict:
    """``top`` over ``base``: tables merge key by key, anything else (arrays too) replaces."""
    out = copy.deepcopy(base)
    for k, v in top.items():
        out[k] = merge_tables(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else copy.deepcopy(v)
    return out


def read_scene_file(path: Path, chain: tuple[Path, ...] = ()) -> dict:
    """A scene file's table, with ``extends = "other.toml"`` (relative to the file) resolved:
    the file's keys are merged over the other file's (:func:`merge_tables`)."""
    if not path.is_file():
        raise ConfigError(f"scene file {str(path)!r}: not found" + (f" (extended by {chain[-1]})" if chain else ""))
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:  # TOML is UTF-8 text: a binary or Latin-1 file ends here
        raise ConfigError(f"{path}: not a TOML text file: byte {exc.start} is not UTF-8") from None
    except RecursionError:  # the parser recurses into nested arrays and inline tables
        raise ConfigError(f"{path}: not a scene file: tables and arrays nest more than {MAX_NESTING} "
                          "levels deep") from None
    except OSError as exc:  # a folder, a file without read permission
        raise ConfigError(f"{path}: cannot be read: {exc.strerror}") from None
    check_nesting(data, f"{path}: not a scene file")
    base = data.pop("extends", None)
    if base is None:
        return data
    if not isinstance(base, str):
        raise ConfigError(f"{path}: extends = {base!r}: must be the path of a scene file (string)")
    base_path = (path.parent / base).resolve()
    if base_path in chain or base_path == path.resolve():
        raise ConfigError(f"{path}: extends = {base!r}: files extend each other in a loop")
    return merge_tables(read_scene_file(base_path, (*chain, path.resolve())), data)


# --------------------------------------------------------------------------------------------
# sweeps
# --------------------------------------------------------------------------------------------


def sweep_cases(config: dict, sweep: SweepSpec) -> list[tuple[str, dict]]:
    """The cases of ``sweep`` over the resolved scene ``config``: (label, config) each, the
    config with the case's values set, ``case`` = label, ``name`` = ``<name>__<label>`` and no
    sweep; ``one_at_a_time`` cases skip the values the config already has (the ``base`` case)."""
    keys = list(sweep.values)
    if sweep.mode == "grid":
        combos = [list(zip(keys, vals)) for vals in itertools.product(*(sweep.values[k] for k in keys))]
    else:
        combos = [[]] + [[(k, v)] for k in keys for v in sweep.values[k] if v != _get_dotted(config, k)]
    out = []
    for combo in combos:
        cfg = copy.deepcopy(config)
        cfg["sweep"] = None
        for k, v in combo:
            set_dotted(cfg, k, v)
        label = "__".join(f"{k.rsplit('.', 1)[-1]}_{v}" for k, v in combo) or "base"
        label = re.sub(r"[^A-Za-z0-9._-]+", "_", label)
        cfg["case"] = label
        cfg["name"] = f"{config['name']}__{label}"
        out.append((label, cfg))
    return out


def _get_dotted(config: dict, key: str) -> Any:
    node: Any = config
    for part in key.split("."):
        node = node[int(part)] if isinstance(node, list) else node.get(part) if isinstance(node, dict) else None
        if node is None:
            return None
    return node


def keys_markdown() -> str:
    """The "Keys" section of ``scenes/README.md``: every key with type, unit, range, default,
    and the ``shape`` keys of each opener type (a test keeps the README in step)."""
    lines = ["| key | type | unit | allowed | default |", "| --- | --- | --- | --- | --- |"]
    for key, tp, unit, allowed, default in schema_table(SceneSpec):
        tp = tp.removeprefix("a ").removeprefix("an ")
        lines.append(f"| `{key}` | {tp} | {unit} | {allowed.replace(' | ', ' / ')} | {default} |")
    lines += ["", *opener_keys_markdown()]
    return "\n".join(lines) + "\n"
