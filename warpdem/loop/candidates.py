"""Candidate effects: physical effects the baseline model may lack, each a scene-level switch.

A :class:`Candidate` has a name, a statement of what it represents, its parameters (each a
:class:`~warpdem.params.Parameter` with SI unit, physical range and default) with the levels
at which the trace switches it on, and a function that turns a parameter vector into scene
overrides (``interactions.0.rolling_friction=0.3``) for a given scene table -- the table is
needed because which entry of ``interactions`` is the soil-soil pair, or which material is
the tool's, is the scene file's choice, not the candidate's.

:data:`CANDIDATES` is the catalogue; :func:`register_candidate` adds one::

    from warpdem.loop import Candidate, register_candidate, interaction_index
    from warpdem.params import Parameter

    register_candidate(Candidate(
        name="soil_restitution",
        represents="energy lost in soil-soil impacts",
        parameters={"restitution": Parameter("1", low=0.05, high=0.95, default=0.6)},
        levels={"restitution": (0.3,)},
        overrides=lambda table, p: [f"interactions.{interaction_index(table, 'soil', 'soil')}"
                                    f".restitution={p['restitution']!r}"],
    ))

Nothing here says which effect a data set lacks: the trace (:mod:`warpdem.loop.trace`) ranks
every registered candidate by simulation alone.
"""
from __future__ import annotations

import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from ..errors import ConfigError
from ..params import DIMENSIONLESS, Parameter
from ..scenes.config import apply_preset_and_overrides
from ..validation.measured import toml_value

__all__ = [
    "CANDIDATES",
    "Candidate",
    "NotApplicable",
    "candidate",
    "combined",
    "interaction_index",
    "register_candidate",
    "role_material",
    "soil_materials",
    "soil_pair_indices",
]


class NotApplicable(ConfigError):
    """A candidate cannot be switched on in a scene (e.g. no such material pair, or the pair's
    law is one whose keys the candidate's overrides would contradict)."""


def role_material(table: Mapping[str, Any], role: str) -> str:
    """The material name of a role in a resolved scene table: ``soil`` (``soil_material``),
    ``tool`` (``opener.material``), ``wall`` (``bin.wall_material``), or a material name."""
    if role == "soil":
        return str(table.get("soil_material", "soil"))
    if role == "tool":
        return str((table.get("opener") or {}).get("material", "steel"))
    if role == "wall":
        return str((table.get("bin") or {}).get("wall_material", "steel"))
    return role


def interaction_index(table: Mapping[str, Any], first: str, second: str) -> int:
    """Index in ``interactions`` of the pair of two roles or materials (:func:`role_material`)
    in a resolved scene table; :class:`NotApplicable` when the scene does not set that pair."""
    pair = sorted((role_material(table, first), role_material(table, second)))
    for i, it in enumerate(table.get("interactions") or []):
        if sorted(it.get("materials") or []) == pair:
            return i
    raise NotApplicable(f"the scene sets no interaction {pair[0]}-{pair[1]} ({first}-{second})")


@dataclass(frozen=True)
class Candidate:
    """An effect the baseline may lack.

    ``parameters``: name -> :class:`Parameter` (SI unit, physical range ``low``..``high``, both
    required, and ``default``); ``levels``: name -> the values the trace switches it on at (one
    or two; default the range's midpoint); ``overrides(table, values)``: the scene overrides
    (``dotted.key=value``) that switch the effect on with ``values`` (name -> value) in the
    resolved scene ``table`` (preset and the condition's overrides applied); ``baseline(table)``:
    the parameter values the scene already has (name -> value), from which the signature is a
    slope -- default the parameters' defaults."""

    name: str
    represents: str
    parameters: Mapping[str, Parameter]
    overrides: Callable[[Mapping[str, Any], Mapping[str, float]], Sequence[str]]
    levels: Mapping[str, Sequence[float]] = field(default_factory=dict)
    baseline: Callable[[Mapping[str, Any]], Mapping[str, float]] | None = None

    def __post_init__(self) -> None:
        if not self.parameters:
            raise ConfigError(f"candidate {self.name!r}: needs at least one parameter")
        for k, p in self.parameters.items():
            if p.low is None or p.high is None or not p.high > p.low:
                raise ConfigError(f"candidate {self.name!r}: parameter {k!r} needs a finite range low < high")
            for v in self.levels.get(k, ()):
                p.check_number(f"{self.name}.{k}", v)
        unknown = set(self.levels) - set(self.parameters)
        if unknown:
            raise ConfigError(f"candidate {self.name!r}: levels of unknown parameters {sorted(unknown)}")

    @property
    def names(self) -> list[str]:
        """The parameter names, in order."""
        return list(self.parameters)

    def bounds(self) -> list[tuple[float, float]]:
        """(low, high) of each parameter, in order."""
        return [(float(p.low), float(p.high)) for p in self.parameters.values()]  # type: ignore[arg-type]

    def signature_levels(self, name: str) -> list[float]:
        """The levels at which the trace switches parameter ``name`` on."""
        given = self.levels.get(name)
        if given:
            return [float(v) for v in given]
        p = self.parameters[name]
        return [0.5 * (float(p.low) + float(p.high))]  # type: ignore[arg-type]

    def baseline_values(self, table: Mapping[str, Any]) -> dict[str, float]:
        """The parameter values the scene ``table`` already has (the point the signature is
        measured from)."""
        if self.baseline is not None:
            return {k: float(v) for k, v in self.baseline(table).items()}
        return {k: float(p.default) for k, p in self.parameters.items()}

    def scene_overrides(self, table: Mapping[str, Any], values: Mapping[str, float]) -> list[str]:
        """The overrides that switch this candidate on at ``values`` (each checked against its
        parameter's range) in the scene ``table``."""
        checked = {k: self.parameters[k].check_number(f"{self.name}.{k}", values[k]) for k in self.parameters}
        return [str(o) for o in self.overrides(table, checked)]

    def describe(self) -> dict:
        """JSON-able record: name, what it represents, each parameter's unit, range, default, levels."""
        return {"name": self.name, "represents": self.represents,
                "parameters": {k: {"unit": p.unit, "low": p.low, "high": p.high, "default": p.default,
                                   "doc": p.doc, "levels": self.signature_levels(k)}
                               for k, p in self.parameters.items()}}


CANDIDATES: dict[str, Candidate] = {}
"""The catalogue: name -> :class:`Candidate` (:func:`register_candidate` adds to it)."""


def register_candidate(c: Candidate, *, replace: bool = False) -> Candidate:
    """Add ``c`` to :data:`CANDIDATES` (``replace``: over one of the same name); returns it."""
    if c.name in CANDIDATES and not replace:
        raise ConfigError(f"candidate {c.name!r}: already registered (replace=True to replace it)")
    CANDIDATES[c.name] = c
    return c


def candidate(name: str) -> Candidate:
    """The registered candidate ``name``; :class:`ConfigError` naming the known ones."""
    if name not in CANDIDATES:
        raise ConfigError(f"candidate {name!r}: unknown; known are {', '.join(CANDIDATES)}")
    return CANDIDATES[name]


def combined(*cands: Candidate) -> Candidate:
    """Several candidates switched on together, as one candidate whose parameters are named
    ``"<candidate>.<parameter>"`` (their ranges, levels and the scene's values each its own):
    what the loop calibrates when it has found more than one effect."""
    if len(cands) < 2:
        raise ConfigError(f"combined: needs at least two candidates, got {len(cands)}")
    params = {f"{c.name}.{k}": p for c in cands for k, p in c.parameters.items()}
    levels = {f"{c.name}.{k}": tuple(c.signature_levels(k)) for c in cands for k in c.parameters}

    def overrides(table: Mapping[str, Any], values: Mapping[str, float]) -> list[str]:
        # each candidate's overrides on the table the ones before it made: a soil-soil effect
        # then reaches a layer material another candidate copied, in either order
        out: list[str] = []
        current: Mapping[str, Any] = table
        for c in cands:
            got = [str(o) for o in c.overrides(current, {k: values[f"{c.name}.{k}"] for k in c.parameters})]
            out += got
            if got and c is not cands[-1]:
                current = apply_preset_and_overrides(dict(current), f"candidate {c.name}", got)
        return out

    def baseline(table: Mapping[str, Any]) -> dict[str, float]:
        return {f"{c.name}.{k}": v for c in cands for k, v in c.baseline_values(table).items()}

    return Candidate(name=" + ".join(c.name for c in cands), represents="; ".join(c.represents for c in cands),
                     parameters=params, overrides=overrides, levels=levels, baseline=baseline)


# --------------------------------------------------------------------------------------------
# the catalogue
# --------------------------------------------------------------------------------------------


def soil_materials(table: Mapping[str, Any]) -> list[str]:
    """The materials of the scene's soil grains, each once: the ``soil_material`` role's first,
    then each layer's own (:func:`role_material`)."""
    soil = role_material(table, "soil")
    out = [soil]
    for lay in table.get("layers") or []:
        mat = str(lay.get("material") or soil)
        if mat not in out:
            out.append(mat)
    return out


def soil_pair_indices(table: Mapping[str, Any], other: str) -> list[int]:
    """Indices in ``interactions`` of every pair of a soil material (:func:`soil_materials`) with
    ``other`` -- ``"soil"``: with a soil material, else a role or material name -- the
    ``soil_material`` role's own pair first (:class:`NotApplicable` when the scene does not set
    it): a soil-soil or soil-tool effect acts on every layer's grains, also where layers have
    materials of their own."""
    first = interaction_index(table, "soil", other)
    soils = set(soil_materials(table))
    partners = soils if other == "soil" else {role_material(table, other)}
    out = [first]
    for i, it in enumerate(table.get("interactions") or []):
        mats = list(it.get("materials") or [])
        if i != first and len(mats) == 2 and any(
                a in soils and b in partners for a, b in (mats, mats[::-1])):
            out.append(i)
    return out


def _soil_pair_key(other: str, key: str) -> Callable[[Mapping[str, Any], Mapping[str, float]], list[str]]:
    def make(table: Mapping[str, Any], values: Mapping[str, float]) -> list[str]:
        (value,) = values.values()
        return [f"interactions.{i}.{key}={toml_value(float(value))}" for i in soil_pair_indices(table, other)]
    return make


def _pair_value(first: str, second: str, key: str, name: str, default: float
                ) -> Callable[[Mapping[str, Any]], dict[str, float]]:
    def base(table: Mapping[str, Any]) -> dict[str, float]:
        it = table["interactions"][interaction_index(table, first, second)]
        return {name: float(it.get(key, default))}
    return base


def _jkr(other: str) -> Callable[[Mapping[str, Any], Mapping[str, float]], list[str]]:
    def make(table: Mapping[str, Any], values: Mapping[str, float]) -> list[str]:
        out = []
        for i in soil_pair_indices(table, other):
            law = table["interactions"][i].get("law", "hertz_mindlin")
            if law not in ("hertz_mindlin", "jkr"):
                # overrides cannot remove the other law's keys: switching law here would be refused
                raise NotApplicable(f"interactions.{i} runs law {law!r}; JKR cohesion replaces only hertz_mindlin")
            out += [f'interactions.{i}.law="jkr"',
                    f"interactions.{i}.surface_energy_J_per_m2={toml_value(float(values['surface_energy']))}"]
        return out
    return make


def _jkr_base(first: str, second: str) -> Callable[[Mapping[str, Any]], dict[str, float]]:
    def base(table: Mapping[str, Any]) -> dict[str, float]:
        it = table["interactions"][interaction_index(table, first, second)]
        return {"surface_energy": float(it.get("surface_energy_J_per_m2", 0.0)) if it.get("law") == "jkr" else 0.0}
    return base


def _free_name(table: Mapping[str, Any], wanted: str, taken: set[str]) -> str:
    """``wanted`` as a material name (letters, digits, ``_``) that the scene and ``taken`` do not use."""
    base = re.sub(r"[^A-Za-z0-9_]", "_", wanted)
    name, n = base, 1
    while name in (table.get("materials") or {}) or name in taken:
        n += 1
        name = f"{base}_{n}"
    return name


def _copied_interactions(table: Mapping[str, Any], copies: Mapping[str, str]) -> list[str]:
    """Overrides appending, for materials ``copies`` (copy -> the material it copies), every
    interaction the copies need: each row of the scene once more for each pair of its materials
    or their copies that has a copy in it (``soil``-``soil`` gives copy-``soil`` and
    copy-copy)."""
    rows = list(table.get("interactions") or [])
    of: dict[str, list[str]] = {}
    for c, src in copies.items():
        of.setdefault(src, []).append(c)
    out, done, n = [], set(), len(rows)
    for row in rows:
        a, b = row["materials"]
        for first in (a, *of.get(a, [])):
            for second in (b, *of.get(b, [])):
                pair = tuple(sorted((first, second)))
                if (first not in copies and second not in copies) or pair in done:
                    continue
                done.add(pair)
                for key, value in row.items():
                    if isinstance(value, dict):
                        raise NotApplicable(f"interactions: the key {key!r} is a table, which an override cannot copy")
                    out.append(f"interactions.{n}.{key}={toml_value(list(pair) if key == 'materials' else value)}")
                n += 1
    return out


def _depth_scale(keys: Sequence[str], what: str) -> Callable[[Mapping[str, Any], Mapping[str, float]], list[str]]:
    """The first of ``keys`` that a layer's material sets times a factor that grows linearly with
    the layer's mid-depth, from 1 at the top layer to the candidate's one factor at the bottom
    layer. A layer whose material another layer shares gets a copy of its own (its interactions
    those of the material it copies, :func:`_copied_interactions`); one whose material is its own
    is scaled where it is."""
    def make(table: Mapping[str, Any], values: Mapping[str, float]) -> list[str]:
        layers = table.get("layers") or []
        if len(layers) < 2:
            raise NotApplicable(f"depth-dependent {what} needs at least two layers")
        (factor,) = values.values()
        if factor == 1.0:
            return []
        soil = role_material(table, "soil")
        mats = [str(lay.get("material") or soil) for lay in layers]
        mids = [0.5 * (float(lay["depth_range_m"][0]) + float(lay["depth_range_m"][1])) for lay in layers]
        top, bottom = min(mids), max(mids)
        out: list[str] = []
        copies: dict[str, str] = {}
        for i, (lay, src, mid) in enumerate(zip(layers, mats, mids)):
            if mid == top:
                continue
            scale = 1.0 + (factor - 1.0) * (mid - top) / (bottom - top)
            mat = table["materials"][src]
            key = next((k for k in keys if mat.get(k) is not None), None)
            if key is None:
                raise NotApplicable(f"materials.{src} sets none of {', '.join(keys)}")
            if mats.count(src) == 1:
                out.append(f"materials.{src}.{key}={toml_value(float(mat[key]) * scale)}")
                continue
            name = _free_name(table, f"{src}_{lay.get('name') or i}", set(copies))
            copies[name] = src
            out += [f"materials.{name}.{k}={toml_value(float(v) * scale if k == key else v)}" for k, v in mat.items()]
            out.append(f"layers.{i}.material={toml_value(name)}")
        return out + _copied_interactions(table, copies)
    return make


register_candidate(Candidate(
    name="rolling_resistance",
    represents="resistance of soil grains to rolling over each other (grain shape and surface roughness): "
               "soil-soil rolling friction coefficient",
    parameters={"rolling_friction": Parameter(DIMENSIONLESS, low=0.0, high=1.0, default=0.0,
                                              doc="soil-soil rolling friction coefficient")},
    levels={"rolling_friction": (0.25, 0.5)},
    overrides=_soil_pair_key("soil", "rolling_friction"),
    baseline=_pair_value("soil", "soil", "rolling_friction", "rolling_friction", 0.0),
))

register_candidate(Candidate(
    name="jkr_cohesion",
    represents="cohesion between soil grains (liquid bridges, clay): JKR adhesion of the soil-soil pair",
    parameters={"surface_energy": Parameter("J/m^2", low=0.0, high=20.0, default=0.0,
                                            doc="soil-soil JKR surface energy")},
    levels={"surface_energy": (2.0, 5.0)},
    overrides=_jkr("soil"),
    baseline=_jkr_base("soil", "soil"),
))

register_candidate(Candidate(
    name="jkr_tool_adhesion",
    represents="soil sticking to the tool: JKR adhesion of the soil-tool pair",
    parameters={"surface_energy": Parameter("J/m^2", low=0.0, high=20.0, default=0.0,
                                            doc="soil-tool JKR surface energy")},
    levels={"surface_energy": (2.0, 5.0)},
    overrides=_jkr("tool"),
    baseline=_jkr_base("soil", "tool"),
))

register_candidate(Candidate(
    name="soil_tool_friction",
    represents="sliding friction of soil on the tool surface: soil-tool static friction coefficient",
    parameters={"static_friction": Parameter(DIMENSIONLESS, low=0.0, high=1.2, default=0.5,
                                             doc="soil-tool static friction coefficient")},
    levels={"static_friction": (0.6, 0.9)},
    overrides=_soil_pair_key("tool", "static_friction"),
    baseline=_pair_value("soil", "tool", "static_friction", "static_friction", 0.5),
))

register_candidate(Candidate(
    name="soil_friction",
    represents="interparticle sliding friction of the soil (internal friction angle): soil-soil static "
               "friction coefficient",
    parameters={"static_friction": Parameter(DIMENSIONLESS, low=0.0, high=1.2, default=0.5,
                                             doc="soil-soil static friction coefficient")},
    levels={"static_friction": (0.3, 0.9)},
    overrides=_soil_pair_key("soil", "static_friction"),
    baseline=_pair_value("soil", "soil", "static_friction", "static_friction", 0.5),
))

register_candidate(Candidate(
    name="impact_damping",
    represents="energy lost in soil-soil impacts, which grows with the impact speed the tool imposes: "
               "soil-soil coefficient of restitution (lower = more damping)",
    parameters={"restitution": Parameter(DIMENSIONLESS, low=0.05, high=0.95, default=0.5,
                                         doc="soil-soil coefficient of restitution")},
    levels={"restitution": (0.2, 0.4)},
    overrides=_soil_pair_key("soil", "restitution"),
    baseline=_pair_value("soil", "soil", "restitution", "restitution", 0.5),
))

register_candidate(Candidate(
    name="subsoil_density",
    represents="soil denser with depth (compaction, a plough pan): each layer's particle density times a factor "
               "growing linearly with its mid-depth, from 1 at the top layer to density_factor at the bottom one "
               "(a layer whose material another shares gets a copy of its own)",
    parameters={"density_factor": Parameter(DIMENSIONLESS, low=0.5, high=2.0, default=1.0,
                                            doc="factor on the bottom layer's particle density (the layers "
                                                "between: linear in depth)")},
    levels={"density_factor": (0.75, 1.5)},
    overrides=_depth_scale(("density_kg_per_m3",), "density"),
))

register_candidate(Candidate(
    name="subsoil_stiffness",
    represents="soil stiffer (compacted) or softer with depth: each layer's shear modulus (or Young's modulus) "
               "times a factor growing linearly with its mid-depth, from 1 at the top layer to stiffness_factor at "
               "the bottom one (the time step follows it through the Rayleigh step; a layer whose material another "
               "shares gets a copy of its own)",
    parameters={"stiffness_factor": Parameter(DIMENSIONLESS, low=0.25, high=4.0, default=1.0,
                                              doc="factor on the bottom layer's shear modulus (the layers "
                                                  "between: linear in depth)")},
    levels={"stiffness_factor": (0.5, 2.0)},
    overrides=_depth_scale(("shear_modulus_Pa", "youngs_modulus_Pa"), "stiffness"),
))


def _diameters(table: Mapping[str, Any]) -> tuple[float, float]:
    """(smallest, mean) particle diameter of the scene's layers (m)."""
    lows, means = [], []
    for lay in table.get("layers") or []:
        size = lay.get("size") or {}
        lo = float(size.get("min_diameter_m", size.get("diameter_m", 0.0)) or 0.0)
        hi = float(size.get("max_diameter_m", lo) or lo)
        if lo > 0:
            lows.append(lo)
            means.append(0.5 * (lo + hi))
    if not lows:
        raise NotApplicable("no layer states its particle diameters (min_diameter_m/max_diameter_m)")
    return min(lows), sum(means) / len(means)


def _bonds(table: Mapping[str, Any], values: Mapping[str, float]) -> list[str]:
    """Parallel bonds between soil grains of critical normal stress ``values['bond_strength']``:
    where the scene bonds already, its strengths scaled alike (the shear/normal ratio kept);
    else bonding switched on with the shear strength half the normal one, the bond radius half
    the smallest grain's radius and a stiffness per unit area of the soil's Young's modulus over
    five mean diameters, E / (5 d) (a soft cement: the bonds do not shorten the Rayleigh step)."""
    sigma = float(values["bond_strength"])
    bonding = table.get("bonding") or {}
    if sigma <= 0.0:
        return ["bonding.enabled=false"]
    if bonding.get("enabled"):
        n0 = _bond_base(table)["bond_strength"]
        s0 = float(bonding.get("critical_shear_stress_Pa") or 0.0)
        return [f"bonding.critical_normal_stress_Pa={toml_value(sigma)}",
                f"bonding.critical_shear_stress_Pa={toml_value(sigma * s0 / n0)}"]
    soil = table["materials"][role_material(table, "soil")]
    nu = float(soil["poisson_ratio"])
    young = 2.0 * float(soil["shear_modulus_Pa"]) * (1.0 + nu)
    d_min, d_mean = _diameters(table)
    stiffness = young / (5.0 * d_mean)
    return ["bonding.enabled=true", f"bonding.bond_radius_m={toml_value(0.25 * d_min)}",
            f"bonding.normal_stiffness_N_per_m3={toml_value(stiffness)}",
            f"bonding.shear_stiffness_N_per_m3={toml_value(0.5 * stiffness)}",
            f"bonding.critical_normal_stress_Pa={toml_value(sigma)}",
            f"bonding.critical_shear_stress_Pa={toml_value(0.5 * sigma)}"]


def _bond_base(table: Mapping[str, Any]) -> dict[str, float]:
    bonding = table.get("bonding") or {}
    if not bonding.get("enabled"):
        return {"bond_strength": 0.0}
    if not bonding.get("critical_normal_stress_Pa"):
        raise NotApplicable("the scene bonds per soil pair (interactions.N.bond_*), not through [bonding]")
    return {"bond_strength": float(bonding["critical_normal_stress_Pa"])}


def _dual_spheres(table: Mapping[str, Any], values: Mapping[str, float]) -> list[str]:
    """Every layer's grains as rigid dual spheres with centre distance ``ratio`` x diameter (0:
    single spheres)."""
    ratio = float(values["center_distance_ratio"])
    out = []
    for i, _ in enumerate(table.get("layers") or []):
        if ratio <= 0.0:
            out.append(f'layers.{i}.shape.template="sphere"')
        else:
            out += [f'layers.{i}.shape.template="dual_sphere"',
                    f"layers.{i}.shape.center_distance_ratio={toml_value(ratio)}"]
    if not out:
        raise NotApplicable("the scene has no layers")
    return out


def _dual_base(table: Mapping[str, Any]) -> dict[str, float]:
    ratios = {float((lay.get("shape") or {}).get("center_distance_ratio") or 0.0)
              if (lay.get("shape") or {}).get("template") == "dual_sphere" else 0.0
              for lay in table.get("layers") or []}
    if len(ratios) > 1:
        raise NotApplicable("the layers have different shapes: one ratio cannot stand for them")
    return {"center_distance_ratio": ratios.pop() if ratios else 0.0}


register_candidate(Candidate(
    name="bond_strength",
    represents="soil aggregates held together (clay, roots, cementation): parallel bonds between soil grains, "
               "broken at a critical normal stress (the shear strength half of it)",
    parameters={"bond_strength": Parameter("Pa", low=0.0, high=1.0e6, default=0.0,
                                           doc="critical normal stress of the soil-soil bonds (0: no bonds)")},
    levels={"bond_strength": (2.0e4, 8.0e4)},
    overrides=_bonds,
    baseline=_bond_base,
))

register_candidate(Candidate(
    name="particle_shape",
    represents="non-spherical grains that interlock: every layer's grains as rigid dual spheres",
    parameters={"center_distance_ratio": Parameter(DIMENSIONLESS, low=0.0, high=1.0, default=0.0,
                                                   doc="dual-sphere centre distance / sphere diameter (0: spheres)")},
    levels={"center_distance_ratio": (0.2, 0.5)},
    overrides=_dual_spheres,
    baseline=_dual_base,
))
