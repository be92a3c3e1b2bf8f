"""Measured data made by warpdem itself with an effect switched on that the baseline lacks (an
undeclared effect), plus noise at a stated level: the loop's end-to-end tests.

The conditions are what a soil-bin study varies: the rake angle (30, 60, 90 deg) at two depths
(7 and 13 mm) of the small quasi-2D bin (tests/loop/tiny_bin.toml). Each condition gives the
mean draught and vertical force of the pass; the first also gives the bed's voidage, as a
soil-bin study reports the bed's bulk density once per bin. Noise: Gaussian, a stated fraction of
each force (``relative_noise``) and a stated absolute voidage noise (``voidage_noise``), both
written as the rows' uncertainty, on a run of a particle seed the loop does not run. With
several seeds each condition is replicated, as a soil bin replicates it: each row the mean of
the noisy replicates, the replicates in its ``replicates`` column.
"""
from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from warpdem.validation import COLUMNS, load_measured, validate

TINY_SCENE = Path(__file__).with_name("tiny_bin.toml")
LAYERED_SCENE = Path(__file__).with_name("tiny_bin_layered.toml")
"""The tiny bin in two layers of its one soil material (top 8 mm, then 12 mm); extends TINY_SCENE."""

CONDITIONS = tuple(f"opener.shape.rake_angle_deg={a!r};opener.depth_m={d!r}"
                   for d in (0.007, 0.013) for a in (30.0, 60.0, 90.0))
"""Rake angle 30/60/90 deg at 7 and 13 mm depth."""

FORCE_METRICS = ("draught_mean_N", "vertical_force_mean_N")
BED_METRICS = ("undisturbed_voidage",)
"""Measured once, in the first condition: a property of the bed, not of the pass."""

MEASURED_SEEDS = (7,)
"""The particle seed of each measured condition's run (not the scene's own, 0, nor the loop's
noise seeds, 1 and 2); more seeds make replicates."""

REPLICATE_SEEDS = (7, 8, 9)
"""Three replicates a condition, as a soil bin replicates it: each row their mean."""


def data_csv(root: Path, case: str, seeds: Sequence[int] = MEASURED_SEEDS) -> Path:
    """Where the end-to-end runs kept under ``root`` keep the case's measured data made from the
    particle ``seeds`` (:func:`make_data`): ``root/data/CASE.csv`` for :data:`MEASURED_SEEDS`,
    else with the seeds named, ``root/data/CASE-seeds-7-8-9.csv``. The test module and
    ``benchmarks/bench_undeclared.py`` share the layout, so the benchmark's folder serves the tests."""
    stem = case if tuple(seeds) == tuple(MEASURED_SEEDS) else f"{case}-seeds-{'-'.join(map(str, seeds))}"
    return Path(root) / "data" / f"{stem}.csv"


def _row_metrics(i: int) -> tuple[str, ...]:
    return FORCE_METRICS + (BED_METRICS if i == 0 else ())


def _scene_beside(folder: Path, source: Path = TINY_SCENE) -> Path:
    """A copy of the scene file ``source`` (the tiny bin or one that extends it) in ``folder``,
    beside a copy of the tiny bin (each rewritten only where it differs); returns the copy's path."""
    folder.mkdir(parents=True, exist_ok=True)
    for path in dict.fromkeys((TINY_SCENE, source)):
        copy = folder / path.name
        if not copy.is_file() or copy.read_text() != path.read_text():
            copy.write_text(path.read_text())
    return folder / source.name


def run_options(root: Path, device: str = "cpu") -> dict:
    """The run options of the end-to-end runs kept under ``root``, for :func:`make_data` and
    ``close_loop`` alike: the settled beds in ``root/beds``, no frame but the pass's first (the
    loop reads the force means, not the trajectory), on ``device``. Every call with the same
    options and folder reuses the runs made before."""
    return dict(cache_dir=Path(root) / "beds", frame_stride=100_000, device=device)


def measured_csv(folder: Path, conditions: Sequence[str], kinds: Sequence[str] | None = None) -> Path:
    """``folder/measured.csv``: one draught row per condition of the tiny bin (1.0 N, uncertainty
    0.03 N; of kind ``kinds[i]``, default ``value``, a ``trend`` row swept over the depth), beside
    a copy of the scene -- input for the loop's checks and machinery, not a measurement."""
    scene = _scene_beside(folder)
    path = folder / "measured.csv"
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for c, kind in zip(conditions, kinds or ("value",) * len(conditions)):
            note = "swept=opener.depth_m values=[0.008, 0.012]" if kind == "trend" else ""
            w.writerow(["synthetic", "", "", scene.name, c, "draught_mean_N", kind, "1.0",
                        "N" if kind == "value" else "-", "0.03", "", "", note])
    return path


def make_data(folder: Path, hidden: Sequence[str], *, relative_noise: float = 0.03, voidage_noise: float = 0.003,
              seeds: Sequence[int] = MEASURED_SEEDS, noise_seed: int = 0, name: str = "measured.csv",
              conditions: Sequence[str] = CONDITIONS, scene: Path = TINY_SCENE, **validate_options) -> Path:
    """Run every condition of ``scene`` (default the tiny bin) with the ``hidden`` overrides, once per particle seed
    of ``seeds`` (none the scene's), add Gaussian noise to each (module docstring) and write the
    CSV ``name`` beside a copy of the scene file (data sets of one folder share their runs);
    returns the CSV's path. One seed: each row that run, its noise's sigma stated as the
    uncertainty; several: replicates, each row their mean with the replicates themselves (the
    loop takes their pooled standard error as the uncertainty)."""
    scene = _scene_beside(folder, scene)
    probe = folder / f"probe-{name}"
    wanted = [(cond, m) for i, cond in enumerate(conditions) for m in _row_metrics(i)]
    with probe.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for cond, m in wanted:
            over = ";".join(o for o in (cond, *hidden) if o)
            w.writerow(["probe", "", "", scene.name, over, m, "value", "1", "N" if m.endswith("_N") else "-",
                        "", "", "", ""])
    res = validate(load_measured(probe), scene_set="paper", out_dir=folder / "hidden", seeds=list(seeds),
                   write_report=False, log=lambda m: None, **validate_options)
    probe.unlink()
    rng = np.random.default_rng(noise_seed)
    rows = [list(COLUMNS)]
    for rr, (cond, m) in zip(res.rows, wanted):
        assert rr.simulated is not None and None not in rr.per_seed, rr.why
        runs = np.array(rr.per_seed, dtype=float)
        sigma = relative_noise * np.abs(runs) if m.endswith("_N") else np.full(runs.size, voidage_noise)
        replicates = runs + rng.normal(scale=sigma)
        stated, listed = ((repr(float(sigma[0])), "") if runs.size == 1
                          else ("", ";".join(map(repr, replicates.tolist()))))
        rows.append(["synthetic", "", "tiny bin pass", scene.name, cond, m, "value", repr(float(replicates.mean())),
                     "N" if m.endswith("_N") else "-", stated, listed, "",
                     "made with " + ("; ".join(hidden) or "nothing hidden")])
    out = folder / name
    with out.open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    return out


CASES = {
    "tool_friction": ["interactions.2.static_friction=0.75"],
    "cohesion": ['interactions.0.law="jkr"', "interactions.0.surface_energy_J_per_m2=3.0"],
    "rolling": ["interactions.0.rolling_friction=0.5"],
    "tool_adhesion": ['interactions.2.law="jkr"', "interactions.2.surface_energy_J_per_m2=4.0"],
    "control": [],
    "two": ["interactions.2.static_friction=0.75", 'interactions.0.law="jkr"',
            "interactions.0.surface_energy_J_per_m2=3.0"],
    "other_form": ['conventions="edem"', 'interactions.0.law="jkr"', "interactions.0.surface_energy_J_per_m2=3.0"],
    "rolling_high": ["interactions.0.rolling_friction=0.9"],
    "soil_friction": ["interactions.0.static_friction=0.8"],
    "impact_damping": ["interactions.0.restitution=0.25"],
    "bonds": ["bonding.enabled=true", "bonding.bond_radius_m=0.00125", "bonding.normal_stiffness_N_per_m3=1.0e8",
              "bonding.shear_stiffness_N_per_m3=5.0e7", "bonding.critical_normal_stress_Pa=5.0e4",
              "bonding.critical_shear_stress_Pa=2.5e4"],
    "shape": ['layers.0.shape.template="dual_sphere"', "layers.0.shape.center_distance_ratio=0.35"],
    # the bottom layer of the layered bin in a soil 1.8 times as dense, as a material of its own
    # ("pan") with the soil's contacts
    "subsoil_density": ["materials.pan.density_kg_per_m3=4590.0", "materials.pan.poisson_ratio=0.38",
                        "materials.pan.shear_modulus_Pa=1000000.0", 'layers.1.material="pan"',
                        *(f"interactions.{3 + i}.{k}={v}" for i, (pair, friction, rolling) in enumerate(
                            (('["pan", "soil"]', 0.6, 0.1), ('["pan", "pan"]', 0.6, 0.1),
                             ('["pan", "steel"]', 0.5, 0.05), ('["pan", "tool"]', 0.3, 0.05)))
                          for k, v in (("materials", pair), ("restitution", 0.6), ("static_friction", friction),
                                       ("rolling_friction", rolling)))],
}
"""Case -> the hidden overrides (interactions 0: soil-soil, 2: soil-tool of tiny_bin.toml)."""

CASE_SCENES = {"subsoil_density": LAYERED_SCENE}
"""Case -> its scene file where that is not the tiny bin (:func:`make_case_data`)."""


def make_case_data(case: str, root: Path, seeds: Sequence[int] = MEASURED_SEEDS, **validate_options) -> Path:
    """The measured data of ``case`` (its hidden overrides, on its scene) from the particle
    ``seeds``, at :func:`data_csv` under ``root``; returns the CSV's path."""
    path = data_csv(root, case, seeds)
    return make_data(path.parent, CASES[case], seeds=seeds, name=path.name,
                     scene=CASE_SCENES.get(case, TINY_SCENE), **validate_options)

OPTIONS = dict(scene_set="paper", design_points=4, stages=1, log=lambda m: None)
"""The loop's own seeds (the baseline's five, the signatures' three, the residual's two); one
stage each: a second runs every signature again from the calibrated model (about 45 min of one
core here)."""


@dataclass(frozen=True)
class Target:
    """What the loop is to find where one effect is hidden: the candidate that represents it, its
    parameter (as the calibration names it), the hidden value and the tolerance within which the
    calibrated value counts as recovered (both in the parameter's unit)."""

    candidate: str
    parameter: str
    value: float
    tolerance: float


TARGETS = {
    "tool_friction": Target("soil_tool_friction", "static_friction", 0.75, 0.15),
    "cohesion": Target("jkr_cohesion", "surface_energy", 3.0, 1.0),
    "rolling": Target("rolling_resistance", "rolling_friction", 0.5, 0.15),
    "rolling_high": Target("rolling_resistance", "rolling_friction", 0.9, 0.2),
    "tool_adhesion": Target("jkr_tool_adhesion", "surface_energy", 4.0, 1.5),
    "soil_friction": Target("soil_friction", "static_friction", 0.8, 0.15),
    "impact_damping": Target("impact_damping", "restitution", 0.25, 0.15),
    "bonds": Target("bond_strength", "bond_strength", 5.0e4, 2.0e4),
    "shape": Target("particle_shape", "center_distance_ratio", 0.35, 0.15),
    "other_form": Target("jkr_cohesion", "surface_energy", 3.0, 1.0),
    "subsoil_density": Target("subsoil_density", "density_factor", 1.8, 0.3),
}
"""Case of one hidden effect -> what the loop is to find (``other_form``: the same cohesion made
under EDEM's conventions, the candidate's form being warpdem's)."""

PAIRS = {"two": frozenset({"soil_tool_friction", "jkr_cohesion"})}
"""Case of two hidden effects -> the two candidates to be found together."""

HALF = 0.5
"""The held-out error after / before at which the loop has cut it by at least half."""


def judge(case: str, res: Any) -> dict[str, bool | None]:
    """The issue's criteria on a case's ``LoopResult``: for one hidden effect (:data:`TARGETS`),
    ``named`` (the one effect switched on, beyond noise in the trace: first, or as good as the
    first and kept by the calibrations of each), ``recovered`` (named, its calibrated value
    within the tolerance), ``halved`` (the held-out error after at most :data:`HALF` of before);
    for two (:data:`PAIRS`), ``together`` (the trace's pair run together is the two) and
    ``both_on`` (both switched on), ``halved`` as above; for the control, ``quiet`` (no
    candidate beyond noise). ``passes``: all of them, for two all but ``halved`` (the issue asks
    that both be found, not how far their joint calibration cuts the error)."""
    tr, cal = res.trace, res.calibration
    ratio = None if cal is None else cal.held_out_ratio
    halved = ratio is not None and ratio <= HALF
    if case in TARGETS:
        t = TARGETS[case]
        named = (res.switched_on == [t.candidate] and tr.best is not None
                 and t.candidate in [tr.best.candidate, *tr.indistinct])
        recovered = named and cal is not None and abs(cal.values[t.parameter] - t.value) <= t.tolerance
        out = {"named": named, "recovered": recovered, "halved": halved}
    elif case in PAIRS:
        pair = PAIRS[case]
        together = tr.joint is not None and frozenset(tr.joint.candidate.split(" + ")) == pair
        both_on = frozenset(res.switched_on) == pair
        return {"together": together, "both_on": both_on, "halved": halved, "passes": together and both_on}
    else:
        out = {"quiet": tr.best is None and cal is None}
    return {**out, "passes": all(out.values())}
