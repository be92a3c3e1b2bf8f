"""Calibrating a candidate's parameters on a training split of the conditions, and the error on
the held-out ones before and after.

Method: a quasi-random design over the parameters' physical range (a scrambled Halton sequence
from :mod:`scipy.stats.qmc`, plus the points already run -- the baseline and the signature
levels, whose run folders are reused), every training condition run at each point through
:func:`warpdem.validation.validate`; per row a quadratic response surface in the parameters,
least squares over the design; the weighted sum of squares (weights 1/sigma^2 of the noise
floor, :func:`warpdem.loop.trace.noise_floor`, with sigma^2 increased by the seed scatter of one
run of the switched-on model where the loop measured it, :func:`warpdem.loop.trace.switched_spread`:
each design point is one run) minimised on the surfaces by
:func:`scipy.optimize.minimize` (L-BFGS-B within the range), started from the best design point;
optionally (``refine``) again on surfaces from a new design in a box about that optimum.
The uncertainty has two parts, added in quadrature: the Gauss-Newton covariance at the
optimum, (J^T W J)^-1 with J the surfaces' gradients, scaled by the reduced chi-square where
that exceeds 1 (the fit is worse than the noise says), and the spread of the optimum over
:data:`DESIGN_BOOTSTRAP` resamples of the design's residuals about its surfaces (each design
point one run, whole points resampled so that the rows of one run stay together): the
surfaces stand in for single runs that scatter, and a quadratic misses part of a response
that bends. Then every condition is run once more at the calibrated values: the
training rows say how well the surface stood in for the simulation, the held-out rows give the
error after, beside the error before. Where those runs fit the training rows worse than the
single run of a design point did (a quadratic over the whole range follows the far points of a
response that bends, as a bed that jams against the tool makes one), the surfaces of the design
points within a quarter of the range of that point are fitted, their optimum is run, and the
runs that fit the training rows better are kept: the calibrated value rests on runs, not on a
surface. Before and after are both means over the baseline's seeds (the scene's
and the noise seeds), so that the seed noise in each is the same and the one the noise floor
states.

Why this and not GrainLearning: GrainLearning (iterative Bayesian filtering over quasi-random
samples, made for DEM) is the right tool for several parameters over many iterations, but its
release (2.0.5) requires numpy < 2, where warpdem runs on numpy 2, each iteration runs every
training condition at a new ensemble of samples (its examples: 14 for two parameters), and a
candidate has one or two parameters; a response surface over a quasi-random design needs a
handful of runs per training condition, all of them kept in the reusable run folders, and
gives a point value with a covariance. The design is the same kind
GrainLearning starts from, so a later switch changes the optimiser, not the runs.
"""
from __future__ import annotations

import itertools
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DIMENSIONLESS, ConfigError
from ..scenes.schema import parse_override
from ..validation.measured import Condition, MeasuredData, parse_overrides
from ..validation.validate import ValidationResult, validate
from .candidates import Candidate
from .trace import (
    NoiseFloor,
    Signature,
    baseline_with_seeds,
    fitted_rows,
    noise_floor,
    noise_pvalue,
    scene_table,
    with_candidate,
)

__all__ = ["DESIGN_BOOTSTRAP", "Calibration", "calibrate", "error_summary", "held_out_split", "split_conditions"]

DESIGN_BOOTSTRAP = 200
"""Resamples of the design's residuals behind the design part of a calibrated value's
uncertainty (:attr:`Calibration.std_parts`)."""


def split_conditions(data: MeasuredData, holdout_every: int = 3) -> tuple[list[int], list[int]]:
    """(training rows, held-out rows): one condition in ``holdout_every`` (rounded down) is held
    out, with every row that needs it. Which ones follows from the conditions' own values, not
    the order of the file: the held-out conditions are those most inside the range the others
    span, so that the calibration sees each varied key's end values and the held-out error
    measures the calibrated model where it is meant to predict, between conditions it saw
    (extrapolating past them mixes in how the effect's form carries there). A condition's
    distance from inside is the number of its scene's varied numeric keys of three or more values
    at whose smallest or largest value it sits; the only condition of its scene is held out
    last. Ties go to conditions spread evenly over the file's order. :class:`ConfigError` when
    that leaves either side empty."""
    if holdout_every < 2:
        raise ConfigError(f"holdout_every = {holdout_every!r}: must be >= 2")
    conds = data.conditions()
    n_held = len(conds) // holdout_every
    if n_held == 0 or n_held == len(conds):
        raise ConfigError(f"{len(conds)} condition(s): holding out one in {holdout_every} leaves "
                          f"{'no held-out' if n_held == 0 else 'no training'} condition; give more conditions or "
                          f"a different holdout_every")
    by_scene: dict[Path, list[int]] = {}
    for j, c in enumerate(conds):
        by_scene.setdefault(c.scene_path, []).append(j)
    outside = [0.0] * len(conds)
    for idx in by_scene.values():
        if len(idx) == 1:
            outside[idx[0]] = math.inf
            continue
        keys = sorted({parse_override(o)[0] for j in idx for o in conds[j].overrides})
        for key in keys:
            values = [data.value_of(conds[j], key) for j in idx]
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
                continue
            if len(set(values)) < 3:
                continue
            lo, hi = min(values), max(values)
            for j, v in zip(idx, values):
                outside[j] += v in (lo, hi)
    held: list[int] = []
    for level in sorted(set(outside)):
        tied = [j for j in range(len(conds)) if outside[j] == level]
        want = n_held - len(held)
        if len(tied) > want:  # spread evenly over the file's order
            tied = [tied[int((q + 0.5) * len(tied) / want)] for q in range(want)]
        held += tied
        if len(held) == n_held:
            break
    return _rows_apart(data, {data.key(conds[j]) for j in held},
                       f"{len(conds)} condition(s): holding out one in {holdout_every}", "a different holdout_every")


def _rows_apart(data: MeasuredData, held: set[str], what: str, instead: str) -> tuple[list[int], list[int]]:
    """(training rows, held-out rows): every row that needs a condition of key in ``held`` is
    held out; :class:`ConfigError` (``what`` leaves ..., give ``instead``) when none is left to train on."""
    test = [i for i, r in enumerate(data.rows) if any(data.key(c) in held for c in r.conditions())]
    train = [i for i in range(len(data.rows)) if i not in set(test)]
    if not train:
        raise ConfigError(f"{what} leaves no training row (every row needs a held-out condition); give more "
                          f"conditions or {instead}")
    return train, test


def held_out_split(data: MeasuredData, named: Sequence[str]) -> tuple[list[int], list[int]]:
    """(training rows, held-out rows) with the conditions ``named`` held out, each with every
    row that needs it. A condition is named ``SCENE.toml:OVERRIDES`` -- the scene file's name and
    its ``;``-separated overrides as the data's columns give them (``SCENE.toml:`` alone: the
    scene as it is) -- or ``OVERRIDES`` alone where the data have one scene file; two spellings
    of the same values are one condition. :class:`ConfigError` naming the value and the data's
    conditions where one names none of them, and where nothing is left to train on."""
    if isinstance(named, (str, bytes)) or not isinstance(named, Sequence) or not named:
        raise ConfigError(f"held_out = {named!r}: must be a list of one or more conditions, each "
                          f"'SCENE.toml:OVERRIDES' or 'OVERRIDES'")
    conds = data.conditions()
    scenes: dict[str, list[Path]] = {}
    for c in conds:
        if c.scene_path not in scenes.setdefault(c.scene_path.name, []):
            scenes[c.scene_path.name].append(c.scene_path)
    have = {data.key(c): c for c in conds}
    listed = "; ".join(f"'{c.scene_path.name}:{';'.join(c.overrides)}'" for c in conds)
    held: set[str] = set()
    for text in named:
        if not isinstance(text, str):
            raise ConfigError(f"held_out condition {text!r}: must be a string 'SCENE.toml:OVERRIDES' or 'OVERRIDES'")
        head, sep, tail = text.partition(":")
        if sep and head.strip().endswith(".toml"):
            name, overrides = head.strip(), tail
        elif len(scenes) == 1:
            name, overrides = next(iter(scenes)), text
        else:
            raise ConfigError(f"held_out condition {text!r}: the data have scene files {', '.join(sorted(scenes))}; "
                              f"name one as 'SCENE.toml:OVERRIDES'")
        if len(scenes.get(name, [])) != 1:
            why = "not a scene file of the data" if name not in scenes else "the name of scene files in two folders"
            raise ConfigError(f"held_out condition {text!r}: {name} is {why}; the data's conditions are {listed}")
        key = data.key(Condition(scenes[name][0], parse_overrides(overrides)))
        if key not in have:
            raise ConfigError(f"held_out condition {text!r}: none of the data's conditions; they are {listed}")
        held.add(key)
    return _rows_apart(data, held, f"held_out = {list(named)!r}", "fewer held-out conditions")


def _terms(theta: np.ndarray) -> np.ndarray:
    """Quadratic design matrix of points ``theta`` (m, k): 1, each theta_j, each theta_j theta_l (j <= l)."""
    m, k = theta.shape
    cols = [np.ones(m)] + [theta[:, j] for j in range(k)]
    cols += [theta[:, j] * theta[:, q] for j, q in itertools.combinations_with_replacement(range(k), 2)]
    return np.stack(cols, axis=1)


def _grad_terms(theta: np.ndarray) -> np.ndarray:
    """The gradient of the quadratic terms at one point (k,): shape (k, terms)."""
    k = theta.size
    rows = []
    for d in range(k):
        g = [0.0] + [1.0 if j == d else 0.0 for j in range(k)]
        g += [(theta[q] if j == d else 0.0) + (theta[j] if q == d else 0.0)
              for j, q in itertools.combinations_with_replacement(range(k), 2)]
        rows.append(g)
    return np.array(rows)


def error_summary(rows: Sequence[int], residual: np.ndarray, sigma: np.ndarray, measured: np.ndarray,
                  metrics: Sequence[str]) -> dict[str, Any]:
    """RMS of residual / sigma and mean |relative error| over ``rows``, and the same per metric."""
    def of(idx: list[int]) -> dict[str, float | None]:
        r = np.array([residual[i] for i in idx], dtype=float)
        ok = np.isfinite(r)
        if not ok.any():
            return {"rms_normalised": None, "mean_abs_relative": None, "n": 0}
        s = np.array([sigma[i] for i in idx])[ok]
        m = np.array([measured[i] for i in idx])[ok]
        rel = np.abs(r[ok][m != 0] / m[m != 0])
        return {"rms_normalised": float(np.sqrt(np.mean((r[ok] / s) ** 2))),
                "mean_abs_relative": float(np.mean(rel)) if rel.size else None, "n": int(ok.sum())}
    out = {"all": of(list(rows))}
    for name in dict.fromkeys(metrics[i] for i in rows):
        out[name] = of([i for i in rows if metrics[i] == name])
    return out


def _unit(unit: str) -> str:
    return "" if unit == DIMENSIONLESS else unit


def _values_text(values: Mapping[str, float]) -> str:
    return ", ".join(f"{n} = {v:.4g}" for n, v in values.items())


def _box_about(u: np.ndarray, half: float) -> np.ndarray:
    """The (k, 2) box of unit coordinates within ``half`` of ``u``, clipped to the range."""
    return np.stack([np.clip(u - half, 0.0, 1.0), np.clip(u + half, 0.0, 1.0)], axis=1)


@dataclass
class Calibration:
    """What :func:`calibrate` found: the calibrated values and their standard deviations (per
    parameter, its unit), the design and its simulated values, and the residual of every row
    before (the baseline, mean over its seeds) and after (runs at the calibrated values with the same seeds)."""

    candidate: Candidate
    train: list[int]
    test: list[int]
    values: dict[str, float]
    std: dict[str, float]
    at_bound: list[str]
    design: list[dict[str, float]]
    reduced_chi2: float
    residual_before: np.ndarray
    residual_after: np.ndarray
    sigma: np.ndarray
    measured: np.ndarray
    metrics: list[str]
    labels: list[str]
    fit_sigma: np.ndarray | None = None
    """Per row, the sigma the fit weighed it by (SI): ``sigma`` and the switched-on runs' seed
    scatter (:func:`calibrate`'s ``seed_spread``); None: ``sigma``."""
    runs: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    after: ValidationResult | None = None
    """The runs at the calibrated values (every condition, the baseline's seeds): the model the
    loop's next stage starts from."""
    alpha: float = 0.05
    """Significance level of :attr:`held_out_before_pvalue`'s note in the report."""
    std_parts: dict[str, dict[str, float | None]] | None = None
    """The two parts of :attr:`std`, which is their root sum of squares: ``measurement``, the
    Gauss-Newton standard deviation from the rows' sigma (scaled by the reduced chi-square where
    that exceeds 1), and ``design``, the spread of the optimum over resamples of the design's
    residuals about its surfaces (the scatter of single runs and what a quadratic misses; None
    where the design has no more points than the surface has terms)."""
    after_sigma: np.ndarray | None = None
    """Per row, the sigma of the residual after that noise alone leaves (SI), were the calibrated
    model the truth: the noise floor of the runs at the calibrated values
    (:func:`~warpdem.loop.trace.noise_floor` of :attr:`after`, ``bed_scatter``: the measurement's
    sigma -- for a row measured once, at least one run's seed scatter, the scatter of the one
    bed it was measured on -- and the mean's seed scatter over their seeds). A switched-on model
    that scatters more than the baseline cannot come closer to the measurements than this."""

    def _before_after(self, rows: Sequence[int]) -> dict[str, dict[str, Any]]:
        """:func:`error_summary` before and after over the rows of ``rows`` that have both (a
        failed run leaves a row without a value after: before and after are of the same rows)."""
        both = [i for i in rows if math.isfinite(self.residual_before[i]) and math.isfinite(self.residual_after[i])]
        return {"before": error_summary(both, self.residual_before, self.sigma, self.measured, self.metrics),
                "after": error_summary(both, self.residual_after, self.sigma, self.measured, self.metrics)}

    def held_out(self) -> dict[str, dict[str, Any]]:
        """Error on the held-out rows before and after (:meth:`_before_after`)."""
        return self._before_after(self.test)

    def training(self) -> dict[str, dict[str, Any]]:
        """Error on the training rows before and after (:meth:`_before_after`)."""
        return self._before_after(self.train)

    @property
    def held_out_before_pvalue(self) -> float:
        """Chi-square p-value of the held-out rows' residual before calibration, sigma taken as
        known: at or above :attr:`alpha` the held-out conditions show no more than noise before,
        so their ratio after / before says little about the calibration. NaN without held-out rows."""
        return noise_pvalue(np.array([self.residual_before[i] / self.sigma[i] for i in self.test], dtype=float))

    @property
    def held_out_noise_rms(self) -> float | None:
        """The RMS residual/σ of the held-out rows that noise alone would leave after, were the
        calibrated model the truth: sqrt(mean((after_sigma / sigma)^2)) over them. Above 1 where
        the runs after scatter more between seeds than the baseline's, or where ``sigma`` leaves
        out the scatter of the one bed a row was measured on (without ``bed_scatter``): the
        yardstick for the error after of a model that scatters. None without
        :attr:`after_sigma` or held-out rows."""
        if self.after_sigma is None or not self.test:
            return None
        return float(np.sqrt(np.mean([(self.after_sigma[i] / self.sigma[i]) ** 2 for i in self.test])))

    def left_pvalue(self, rows: Sequence[int]) -> float:
        """Chi-square p-value of the residual after over ``rows`` against :attr:`after_sigma`
        (:func:`~warpdem.loop.trace.noise_pvalue`): small where the calibrated model leaves more
        than its own noise. NaN without :attr:`after_sigma`, or where no row has a value after."""
        if self.after_sigma is None:
            return math.nan
        return noise_pvalue(np.array([self.residual_after[i] / self.after_sigma[i] for i in rows], dtype=float))

    @property
    def held_out_after_pvalue(self) -> float:
        """:meth:`left_pvalue` of the held-out rows: at or above :attr:`alpha` what the calibrated
        model leaves there is within its own noise."""
        return self.left_pvalue(self.test)

    @property
    def held_out_ratio(self) -> float | None:
        """RMS normalised held-out residual after / before (below 0.5: the error fell by half)."""
        h = self.held_out()
        b, a = h["before"]["all"]["rms_normalised"], h["after"]["all"]["rms_normalised"]
        return None if b is None or a is None or b == 0 else a / b

    def describe(self) -> dict:
        """JSON-able record."""
        def f(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None
        return {"candidate": self.candidate.name, "values": self.values, "std": self.std,
                "std_parts": self.std_parts, "at_bound": self.at_bound,
                "design": self.design, "reduced_chi2": f(self.reduced_chi2), "train_rows": self.train,
                "test_rows": self.test, "held_out": self.held_out(), "training": self.training(),
                "held_out_ratio": self.held_out_ratio,
                "held_out_before_pvalue": f(self.held_out_before_pvalue),
                "held_out_noise_rms": self.held_out_noise_rms, "held_out_after_pvalue": f(self.held_out_after_pvalue),
                "rows": [{"label": self.labels[i], "split": "held-out" if i in self.test else "train",
                          "measured": f(self.measured[i]), "sigma": f(self.sigma[i]),
                          "fit_sigma": f((self.sigma if self.fit_sigma is None else self.fit_sigma)[i]),
                          "residual_before": f(self.residual_before[i]), "residual_after": f(self.residual_after[i]),
                          "after_sigma": None if self.after_sigma is None else f(self.after_sigma[i])}
                         for i in sorted((*self.train, *self.test))],
                "runs": self.runs, "notes": self.notes}

    def markdown(self) -> str:
        """The calibrated values and the before/after table."""
        c = self.candidate
        vals = ", ".join(f"{k} = {self.values[k]:.4g} ± {self.std[k]:.2g} {_unit(c.parameters[k].unit)}".rstrip()
                         for k in c.names)
        lines = [f"## Calibration of {c.name}", "", f"{vals} (training rows {len(self.train)}, design points "
                 f"{len(self.design)}, reduced chi-square {self.reduced_chi2:.3g}).", ""]
        if self.std_parts is not None:
            def part(v: float | None) -> str:
                return "–" if v is None else f"{v:.2g}"
            lines += ["Of each ±: " + "; ".join(
                f"{k} {part(self.std_parts['measurement'][k])} from the rows' σ and "
                f"{part(self.std_parts['design'][k])} from the design's own scatter" for k in c.names)
                + " (root sum of squares).", ""]
        if self.fit_sigma is not None:
            grew = [i for i in self.train if self.fit_sigma[i] > 2.0 * self.sigma[i]]
            lines += [f"The fit weighs each row by 1/(σ² + s²), s the seed scatter of one switched-on run; on "
                      f"{len(grew)} of {len(self.train)} training rows s is more than √3 σ.", ""]
        if self.at_bound:
            lines += [f"At the end of its range: {', '.join(self.at_bound)} (the data want it further).", ""]
        lines += ["| split | metric | rows | RMS residual/σ before | after | mean abs error before | after |",
                  "| --- | --- | ---: | ---: | ---: | ---: | ---: |"]

        def fmt(v: float | None, pct: bool = False) -> str:
            return "–" if v is None else (f"{100 * v:.1f} %" if pct else f"{v:.3g}")
        for split, summ in (("held-out", self.held_out()), ("train", self.training())):
            for name in summ["before"]:
                b, a = summ["before"][name], summ["after"][name]
                lines.append(f"| {split} | {name} | {b['n']} | {fmt(b['rms_normalised'])} | "
                             f"{fmt(a['rms_normalised'])} | {fmt(b['mean_abs_relative'], True)} | "
                             f"{fmt(a['mean_abs_relative'], True)} |")
        ratio = self.held_out_ratio
        if ratio is not None:
            lines += ["", f"Held-out RMS residual/σ after / before: {ratio:.3g}."]
            floor, pa = self.held_out_noise_rms, self.held_out_after_pvalue
            if floor is not None:
                lines += ["", f"What noise alone leaves after on the held-out rows, were the calibrated model the "
                              f"truth (the measurement's σ, at least one run's seed scatter where a row was "
                              f"measured once: the bed it was measured on; and the seed scatter of the runs' mean): "
                              f"RMS residual/σ {floor:.3g}; against it, the held-out residual after is "
                              + (f"within that noise (chi-square p = {pa:.3g})." if pa >= self.alpha
                                 else f"more than that noise (chi-square p = {pa:.2g}).")]
            p = self.held_out_before_pvalue
            if p >= self.alpha:
                lines += ["", f"Before the calibration the held-out rows show no more than noise (chi-square p = "
                              f"{p:.3g}): the held-out conditions barely feel what was missing, so their ratio "
                              f"says little about the calibration."]
            if ratio > 1.0:
                lines += ["", "**The held-out error rose**: what was calibrated on the training conditions does not "
                              "carry over to those it did not see (the effect's form may not be the data's, or the "
                              "calibration fits what is left of another effect)."]
        lines += [*(f"Note: {n}" for n in self.notes)]
        return "\n".join(lines) + "\n"


def calibrate(data: MeasuredData, cand: Candidate, baseline: ValidationResult, noise: NoiseFloor, *,
              signature: Signature | None = None, train: Sequence[int] | None = None,
              test: Sequence[int] | None = None, holdout_every: int = 3, design_points: int | None = None,
              extra_points: Sequence[Mapping[str, float]] = (), refine: int = 0, seed: int = 0,
              noise_seeds: Sequence[int] | None = None, seed_spread: np.ndarray | None = None, alpha: float = 0.05,
              scene_set: str = "cpu", device: str = "cpu", out_dir: str | os.PathLike = "out/loop",
              log: Callable[[str], None] | None = None, **validate_options: Any) -> Calibration:
    """Calibrate ``cand``'s parameters on the training rows (default :func:`split_conditions`)
    and run every condition at the calibrated values (the module docstring says how).
    ``design_points``: quasi-random points per parameter beyond those already run (default
    twice the surface's terms in all); ``signature``: the trace's, whose levels (of a Morris signature: its
    design points) join the design; ``extra_points``:
    more design points (parameter name -> value; e.g. settings an earlier stage ran);
    ``refine``: how many times a new design is laid in a box about the optimum (a quarter of
    the range each side, halved each time) and the optimum found again on the surfaces from the
    points inside it;
    ``noise_seeds``: the seeds beside the scene's that the run at the calibrated values is
    repeated with (default the baseline's), so that the error after is a mean over the same
    seeds as the error before. ``seed_spread``: per row, one run's seed-to-seed spread (SI) of
    the model with ``cand`` switched on (:func:`~warpdem.loop.trace.switched_spread`); each design
    run is one such run, so the fit weighs each row by 1 / (sigma^2 + seed_spread^2), sigma the
    noise floor's (default: sigma alone). The errors before and after are both in units of
    sigma. ``alpha``: the report notes held-out rows whose error before is within noise at this
    level (:attr:`Calibration.held_out_before_pvalue`)."""
    from scipy import optimize, stats

    if train is None or test is None:
        train, test = split_conditions(data, holdout_every)
    fitted = set(fitted_rows(data.rows))
    train = [i for i in train if i in fitted]
    test = [i for i in test if i in fitted]
    notes: list[str] = []
    seen = {data.key(c) for i in train for c in data.rows[i].conditions()}
    if len(seen) == 1:
        notes.append("every training row is of one condition: effects that move its metrics alike cannot be told "
                     "apart there, and the calibrated value may rest on little (give conditions of several depths, "
                     "speeds or angles, or another --holdout-every)")
    names, bounds = cand.names, np.array(cand.bounds())
    k = len(names)
    lo, hi = bounds[:, 0], bounds[:, 1]
    n_terms = 1 + k + k * (k + 1) // 2
    n_new = design_points * k if design_points is not None else 2 * n_terms
    base = (signature.base if signature is not None
            else cand.baseline_values(scene_table(data, data.rows[0].condition, scene_set)))
    points = [np.array([base[n] for n in names])]
    if signature is not None and signature.design:  # a Morris signature's points: their runs exist
        points += [np.array([float(pt[n]) for n in names]) for pt in signature.design]
    elif signature is not None:
        for j, n in enumerate(names):
            for lv in signature.levels[n]:
                p = points[0].copy()
                p[j] = lv
                points.append(p)
    points += [np.array([float(pt[n]) for n in names]) for pt in extra_points]
    if n_new > 0:
        sample = stats.qmc.Halton(d=k, scramble=True, seed=seed).random(n_new)
        points += list(stats.qmc.scale(sample, lo, hi))
    rows = list(train)
    measured = np.array([rr.row.value for rr in baseline.rows])
    sigma = noise.total
    # the weights of the fit: a row whose switched-on runs scatter between seeds can be matched
    # no closer than that scatter
    fit_sigma = sigma if seed_spread is None else np.sqrt(sigma**2 + np.nan_to_num(seed_spread) ** 2)
    runs: list[str] = []
    base_sim = np.array([np.nan if not rr.per_seed or rr.per_seed[0] is None else rr.per_seed[0]
                         for rr in baseline.rows])
    # scale each parameter to [0, 1] so the quadratic is well conditioned
    span = np.where(hi > lo, hi - lo, 1.0)

    def unit(t: np.ndarray) -> np.ndarray:
        return (t - lo) / span

    def simulate(pts: Sequence[np.ndarray], first: int) -> np.ndarray:
        out = np.full((len(pts), len(data.rows)), np.nan)
        for p_i, p in enumerate(pts):
            if first + p_i == 0 and signature is not None:  # the baseline point is the scene's: its runs exist
                out[p_i] = base_sim
                continue
            vals = {n: float(v) for n, v in zip(names, p)}
            res = validate(with_candidate(data, cand, vals, scene_set, rows), scene_set=scene_set, device=device,
                           out_dir=out_dir, seeds=None, write_report=False, log=log, **validate_options)
            runs.extend(str(r.out_dir) for r in res.runs)
            for i, rr in zip(rows, res.rows):
                out[p_i, i] = np.nan if rr.simulated is None else rr.simulated
        return out

    def in_box(box: np.ndarray) -> np.ndarray:
        """Which design points lie in ``box`` ((k, 2) in unit coordinates)."""
        u = unit(theta)
        return np.all((u >= box[:, 0] - 1e-12) & (u <= box[:, 1] + 1e-12), axis=1)

    def surfaces_on(inside: np.ndarray, say: bool) -> tuple[np.ndarray, list[int]]:
        """Per training row the quadratic's coefficients over the design points ``inside``."""
        coef: dict[int, np.ndarray] = {}
        for i in rows:
            ok = inside & np.isfinite(sims[:, i])
            if ok.sum() < n_terms:
                if say:
                    notes.append(f"{baseline.rows[i].row.label}: {int(ok.sum())} design values, fewer than the "
                                 f"surface's {n_terms} terms; left out of the fit")
                continue
            coef[i], *_ = np.linalg.lstsq(_terms(unit(theta[ok])), sims[ok, i], rcond=None)
        used = sorted(coef)
        return (np.stack([coef[i] for i in used]) if used else np.zeros((0, n_terms))), used

    def optimum(C: np.ndarray, used: list[int], box: np.ndarray) -> tuple[np.ndarray, float]:
        m, w = measured[used], 1.0 / fit_sigma[used] ** 2

        def objective(u: np.ndarray) -> float:
            r = C @ _terms(u[None, :])[0] - m
            return float(np.sum(w * r * r))

        def gradient(u: np.ndarray) -> np.ndarray:
            r = C @ _terms(u[None, :])[0] - m
            return 2.0 * ((C @ _grad_terms(u).T).T @ (w * r))

        inside = in_box(box)
        starts = unit(theta[inside]) if inside.any() else np.mean(box, axis=1)[None, :]
        u0 = np.clip(starts[int(np.argmin([objective(u) for u in starts]))], box[:, 0], box[:, 1])
        opt = optimize.minimize(objective, u0, jac=gradient, method="L-BFGS-B", bounds=[tuple(b) for b in box])
        u = np.clip(opt.x, box[:, 0], box[:, 1])
        return u, objective(u)

    sims = simulate(points, 0)
    theta = np.array(points)
    box = np.array([[0.0, 1.0]] * k)
    C, used = surfaces_on(np.ones(len(points), dtype=bool), True)
    if not used:
        raise ConfigError(f"calibrate {cand.name}: no training row has enough design values for a response surface")
    u_star, chi2 = optimum(C, used, box)
    for r in range(refine):
        # a quadratic over the whole range stands in poorly for a response that bends: a new
        # design in a box about the optimum, and the surfaces from the points inside it
        local = _box_about(u_star, 0.25 * 0.5**r)
        sample = stats.qmc.Halton(d=k, scramble=True, seed=seed + 1 + r).random(max(n_new, n_terms))
        more = [lo + (local[:, 0] + q * (local[:, 1] - local[:, 0])) * span for q in sample]
        sims = np.vstack([sims, simulate(more, len(points))])
        points += more
        theta = np.array(points)
        C_local, used_local = surfaces_on(in_box(local), False)
        if len(used_local) < len(used):  # too few points inside for some row: keep the whole range's fit
            notes.append(f"refinement {r + 1}: too few design values inside its box for every row; kept the "
                         f"surfaces over the whole range")
            break
        box, C, used = local, C_local, used_local
        u_star, chi2 = optimum(C, used, box)
    def uncertainty(C: np.ndarray, used: list[int], box: np.ndarray, u_star: np.ndarray,
                    chi2: float) -> tuple[np.ndarray, np.ndarray, float, list[str]]:
        """(measurement part, design part, reduced chi-square, notes) of the uncertainty at
        ``u_star`` on the surfaces ``C`` over the design points in ``box`` (per parameter unit)."""
        said = []
        w = 1.0 / fit_sigma[used] ** 2
        J = (C @ _grad_terms(u_star).T) / span[None, :]  # per parameter unit
        red = chi2 / max(1, len(used) - k)
        try:
            cov = np.linalg.inv(J.T @ (w[:, None] * J)) * max(1.0, red)
            measured_std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        except np.linalg.LinAlgError:
            measured_std = np.full(k, np.inf)
            said.append("the surfaces' gradient is singular at the optimum: no uncertainty")
        # the surfaces are fitted to single runs: the scatter of those runs, and what a quadratic
        # misses, move the optimum as well (a residual bootstrap of the design)
        common = in_box(box) & np.all(np.isfinite(sims[:, used]), axis=1)
        X = _terms(unit(theta[common]))
        n_pts = int(common.sum())
        design_std = np.full(k, np.nan)
        if n_pts > n_terms:
            fit = X @ C.T
            resid = (sims[common][:, used] - fit) * math.sqrt(n_pts / (n_pts - n_terms))
            rng = np.random.default_rng(seed)
            draws = []
            for _ in range(DESIGN_BOOTSTRAP):
                y = fit + resid[rng.integers(0, n_pts, n_pts)]
                Cb, *_ = np.linalg.lstsq(X, y, rcond=None)
                draws.append(optimum(Cb.T, used, box)[0])
            design_std = np.std(np.array(draws), axis=0, ddof=1) * span
        else:
            said.append(f"{n_pts} design points for a surface of {n_terms} terms: the design's own scatter is not "
                        f"in the uncertainty")
        return measured_std, design_std, red, said

    if noise_seeds is None:
        noise_seeds = [int(s) for s in baseline.seeds if s is not None]

    def run_after(u: np.ndarray) -> tuple[dict[str, float], ValidationResult, np.ndarray, float]:
        """Every condition at the unit point ``u``, over the baseline's seeds: (values, runs,
        residuals, chi-square over the fitted training rows weighed as the fit weighs them)."""
        vals = {n: float(lo[j] + u[j] * span[j]) for j, n in enumerate(names)}
        got = baseline_with_seeds(with_candidate(data, cand, vals, scene_set), noise_seeds, scene_set=scene_set,
                                  device=device, out_dir=out_dir, log=log, **validate_options)
        runs.extend(str(r.out_dir) for r in got.runs)
        resid = np.array([np.nan if rr.residual is None else rr.residual for rr in got.rows])
        return vals, got, resid, float(np.nansum((resid[used] / fit_sigma[used]) ** 2))

    values, res, after, after_chi2 = run_after(u_star)
    # the surfaces stand in for the simulation: where the runs at their optimum fit the training
    # rows worse than the single run of a design point did (a quadratic over the whole range
    # following a far point of a response that bends), the surfaces of the points about that
    # design point are fitted and their optimum run; the runs that fit the training rows best
    # are kept, so the choice rests on runs, not on a surface
    ok = np.all(np.isfinite(sims[:, used]), axis=1)
    design_chi2 = np.where(ok, np.nansum((sims[:, used] - measured[used]) ** 2 / fit_sigma[used] ** 2, axis=1), np.inf)
    best = int(np.argmin(design_chi2))
    if design_chi2[best] < after_chi2:
        at = {n: float(v) for n, v in zip(names, theta[best])}
        said = (f"the runs at the surfaces' optimum, {_values_text(values)}, fit the training rows worse "
                f"(chi-square {after_chi2:.3g}) than the single run of the design point {_values_text(at)} "
                f"({design_chi2[best]:.3g})")
        local = _box_about(unit(theta[best]), 0.25)
        inside = in_box(local)
        C_l, used_l = surfaces_on(inside, False)
        if inside.sum() > n_terms and used_l == used:
            u_l, chi2_l = optimum(C_l, used_l, local)
            values_l, res_l, after_l, after_chi2_l = run_after(u_l)
            if after_chi2_l < after_chi2:
                notes.append(f"{said}: the surfaces of the {int(inside.sum())} design points within a quarter of "
                             f"the range of it give {_values_text(values_l)}, whose runs fit them better "
                             f"({after_chi2_l:.3g}), and are kept")
                C, box, u_star, chi2 = C_l, local, u_l, chi2_l
                values, res, after = values_l, res_l, after_l
            else:
                notes.append(f"{said}; the surfaces about it give {_values_text(values_l)}, whose runs fit them no "
                             f"better ({after_chi2_l:.3g}): the surfaces' optimum is kept, and may rest on a poor "
                             f"surface (--design-points, --refine)")
        else:
            notes.append(f"{said}, and too few design points lie about it for surfaces of their own: the calibrated "
                         f"values may rest on a poor surface (--design-points, --refine)")
    # the uncertainty of the surfaces whose optimum is kept
    measured_std, design_std, red, said = uncertainty(C, used, box, u_star, chi2)
    notes += said
    std = np.sqrt(measured_std**2 + np.nan_to_num(design_std) ** 2)
    at_bound = [n for j, n in enumerate(names) if u_star[j] <= 1e-6 or u_star[j] >= 1 - 1e-6]
    # a standard error no narrower than that of a uniform over the range (span / sqrt(12)): the
    # training rows add nothing to what the range alone says
    notes += [f"{n}: its uncertainty (± {std[j]:.3g}) is no narrower than a uniform spread over its range "
              f"({lo[j]:.3g} to {hi[j]:.3g}, ± {span[j] / math.sqrt(12.0):.3g}): the training rows do not determine it"
              for j, n in enumerate(names) if std[j] >= span[j] / math.sqrt(12.0)]
    after_sigma = noise_floor(res, noise.min_relative_uncertainty, bed_scatter=True).total
    lost = [rr for i, rr in enumerate(res.rows) if i in fitted and rr.simulated is None]
    if lost:  # a seed's run failed (its why says how): the row has no mean over the seeds
        notes.append(f"the runs at the calibrated values gave no value on {len(lost)} of {len(fitted)} fitted rows "
                     f"({lost[0].why}): the error after is of the rows that have one")
    before = np.array([np.nan if rr.residual is None else rr.residual for rr in baseline.rows])
    return Calibration(
        candidate=cand, train=train, test=test, values=values, std={n: float(s) for n, s in zip(names, std)},
        at_bound=at_bound, design=[{n: float(v) for n, v in zip(names, p)} for p in points], reduced_chi2=red,
        std_parts={"measurement": {n: float(v) for n, v in zip(names, measured_std)},
                   "design": {n: None if not math.isfinite(v) else float(v) for n, v in zip(names, design_std)}},
        residual_before=before, residual_after=after, sigma=sigma, measured=measured,
        metrics=[rr.row.metric for rr in baseline.rows], labels=[rr.row.label for rr in baseline.rows],
        fit_sigma=None if seed_spread is None else fit_sigma, runs=list(dict.fromkeys(runs)), notes=notes, after=res,
        alpha=alpha, after_sigma=after_sigma)
