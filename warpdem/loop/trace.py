"""Tracing the residual to the effect the model lacks.

1. Baseline: every measured condition run through :func:`warpdem.validation.validate` with the
   scene files as given, with the scene's own seed and ``noise_seeds`` more. The signatures
   (3.) are changes from the baseline runs of the scene's seed and ``signature_seeds``; the
   residual of each row is simulated - measured, the simulated value the mean over the other
   noise seeds (:func:`split_seeds`), so that its seed noise is not the signatures' (a
   signature and a residual from the same baseline run share that run's noise with the same
   sign, and a candidate that does nothing then fits part of the residual; measured in
   tests/loop/test_seed_independence.py).
2. Noise floor: per row, sigma^2 = u^2 + s^2 / n + (f |measured|)^2 -- ``u`` the measurement's
   standard deviation (the ``uncertainty`` column, else the standard error of the
   ``replicates``, their spread pooled over the rows of the same metric and kind), ``s`` the
   simulation's seed-to-seed standard deviation of that metric (pooled likewise: DEM results
   are chaotic, a few seeds give a poor spread per row; from every seed of the baseline), ``n``
   the number of seeds the residual averages and ``f`` a relative floor
   (``min_relative_uncertainty``) so that a row nobody gave an uncertainty for cannot weigh
   without bound. A candidate's fit is weighted by sigma^2 + s^2 (:attr:`NoiseFloor.fit`):
   its signature comes from one run per setting, which carries a run's seed noise. The
   yardstick of the runs after a calibration also counts the bed a row was measured on
   (``bed_scatter``: a row measured once has u^2 at least s^2 of the calibrated model), and
   so may the trace's own (:func:`noise_floor`).
3. Signature: each candidate (:mod:`warpdem.loop.candidates`) switched on at each of its levels
   (one parameter at a time, the others at the scene's values), every condition run again
   through the same run machinery (one run folder per condition and setting, reused on the
   next call); per row and parameter the signature is the slope d simulated / d parameter
   from the scene's value (through the scene-seed baseline run, so that the seed's noise
   largely cancels), least squares over the levels; with two levels the response is a curve
   (:meth:`Signature.response`: a quadratic through the scene's value and the two levels, its
   tangent beyond them).
   A candidate of k >= 2 parameters instead gets SALib's Morris method (:func:`_morris`): a box
   per parameter from the scene's value to its farthest level (the same levels, the same rule
   where the scene already has one), ``sensitivity_trajectories`` r trajectories on a grid of
   four levels from a fixed seed (the same r (k + 1) points, so the same run folders, on every
   call), each point every condition run with the same seeds; per row the point's value is the
   mean over them, an elementary effect the difference of two points of the same seeds (the
   seed's noise largely cancels, as in a pair above). The slope is Morris's mu, the mean
   elementary effect, in SI per parameter unit (SALib gives it per fraction of the box); mu*
   and sigma are kept, and the trace's report says per candidate whether its parameters act on
   each other or non-linearly (sigma large against mu*, beyond the seed noise). Such a
   signature has no one-at-a-time curve: its change is its slopes times the parameter change.
   Runs: r (k + 1) settings x seeds x conditions, against k x levels settings one at a time.
4. Ranking: per candidate a weighted nonlinear least-squares fit of -residual (what the model
   must move by) on its response curve (:meth:`Signature.change_at`) over the physical range,
   weights 1/sigma^2, no intercept (:func:`fit_signature`: a grid over the range, then scipy's
   bounded least squares; :func:`fit_candidate` fits given columns linearly, by statsmodels WLS
   where it is installed, else the same in numpy). Its evidence: the explained fraction of the
   weighted residual (1 - SSR/SSR0), the parameter change and the implied value (within the physical
   range?), the F-test p-value against the null (nothing switched on), the chi-square p-value
   of the fall in the weighted residual when sigma is taken as known, and AIC/BIC beside the
   null's. A candidate explains the residual beyond noise when both p-values lie below
   ``alpha`` / the number of candidates (Bonferroni) and its implied value is in range;
   candidates are ranked by that, then by the fall in BIC. When none does, the trace says
   "no candidate explains the residual beyond noise".

Rows of kind ``trend`` (a sign, not a quantity that moves linearly) are not fitted.
"""
from __future__ import annotations

import dataclasses
import importlib.util
import math
import numbers
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError, bad_value, check_whole, range_text
from ..scenes.config import apply_preset_and_overrides
from ..scenes.schema import parse_override
from ..validation.measured import Condition, MeasuredData, MeasuredRow
from ..validation.validate import SCENE_SETS, RowResult, ValidationResult, check_seeds, validate
from .candidates import CANDIDATES, Candidate, NotApplicable

__all__ = [
    "NONE_BEYOND_NOISE",
    "CandidateFit",
    "NoiseFloor",
    "Signature",
    "Trace",
    "baseline_with_seeds",
    "PAIR_CANDIDATES",
    "PairSignature",
    "check_pair_candidates",
    "check_sensitivity_trajectories",
    "check_trace_options",
    "fit_candidate",
    "fit_added",
    "fit_pair",
    "fit_signature",
    "fitted_rows",
    "interacting_pair",
    "noise_floor",
    "rank",
    "seed_residual",
    "split_seeds",
    "switched_spread",
    "scene_table",
    "signature",
    "signature_or_skip",
    "trace",
    "with_candidate",
]

NONE_BEYOND_NOISE = "no candidate explains the residual beyond noise"


# --------------------------------------------------------------------------------------------
# conditions with a candidate switched on
# --------------------------------------------------------------------------------------------


def scene_table(data: MeasuredData, condition: Condition, scene_set: str) -> dict:
    """The resolved scene table of ``condition`` under ``scene_set`` (its preset, then the
    condition's overrides): what a candidate reads to find its keys."""
    preset = SCENE_SETS[scene_set]
    table = data._checker.table(condition.scene_path)
    overrides = ([] if preset is None else [f"preset={preset}"]) + list(condition.overrides)
    return apply_preset_and_overrides(table, str(condition.scene_path), overrides)


def _merge(overrides: Sequence[str], extra: Sequence[str]) -> tuple[str, ...]:
    keys = {parse_override(o)[0] for o in extra}
    return (*(o for o in overrides if parse_override(o)[0] not in keys), *extra)


def with_candidate(data: MeasuredData, cand: Candidate, values: Mapping[str, float], scene_set: str,
                   rows: Sequence[int] | None = None) -> MeasuredData:
    """``data`` (its rows ``rows``, default all) with ``cand`` switched on at ``values`` in every
    condition: its overrides appended to each row's (and each reference condition's), replacing
    a setting of the same key. :class:`NotApplicable` where a scene cannot take it."""
    out = []
    for i in (range(len(data.rows)) if rows is None else rows):
        row = data.rows[i]
        extra = cand.scene_overrides(scene_table(data, row.condition, scene_set), values)
        changes: dict[str, Any] = {"overrides": _merge(row.overrides, extra)}
        if row.relative_to is not None:
            ref = Condition(row.scene_path, row.relative_to)
            changes["relative_to"] = _merge(row.relative_to, cand.scene_overrides(scene_table(data, ref, scene_set),
                                                                                  values))
        out.append(dataclasses.replace(row, **changes))
    return MeasuredData(rows=out, files=list(data.files))


# --------------------------------------------------------------------------------------------
# noise floor
# --------------------------------------------------------------------------------------------


def fitted_rows(rows: Sequence[MeasuredRow]) -> list[int]:
    """Indices of the rows the trace fits (every kind but ``trend``)."""
    return [i for i, r in enumerate(rows) if r.kind != "trend"]


def _measurement_sigma(rows: Sequence[RowResult]) -> np.ndarray:
    """Per row, the measurement's sigma (SI): its stated uncertainty, else the standard error of
    its replicates, their standard deviation pooled over the rows of its metric and kind that
    give replicates (three replicates give as poor a spread per row as three seeds do, and a row
    whose few replicates happen to agree would weigh without measure), else 0."""
    spread = [float(np.std(rr.row.replicates, ddof=1)) if not rr.row.uncertainty and len(rr.row.replicates) > 1
              else None for rr in rows]
    pooled = _pooled_by_metric(rows, spread)
    return np.array([float(rr.row.uncertainty) if rr.row.uncertainty
                     else p / math.sqrt(len(rr.row.replicates)) if s is not None else 0.0
                     for rr, s, p in zip(rows, spread, pooled)])


@dataclass
class NoiseFloor:
    """Per row: the measurement's sigma, the simulation's pooled seed-to-seed sigma (one run),
    the number of seeds the residual averages and the combined sigma of the residual (SI)."""

    measurement: np.ndarray
    simulation: np.ndarray
    seeds: int
    total: np.ndarray
    min_relative_uncertainty: float
    signature_seeds: int = 1
    bed_scatter: bool = False
    """Whether a row measured once counts the scatter of its one bed (:func:`noise_floor`)."""

    @property
    def fit(self) -> np.ndarray:
        """The sigma a candidate's fit is weighted by: :attr:`total` and the seed noise of the
        signature, a mean over ``signature_seeds`` runs per setting (a signature run that settles
        its own bed carries a whole run's seed-to-seed spread; leaving it out lets the noisiest
        signature fit the noise)."""
        return np.sqrt(self.total**2 + self.simulation**2 / max(1, self.signature_seeds))

    def describe(self) -> dict:
        """JSON-able record."""
        return {"measurement_sigma": self.measurement.tolist(), "simulation_sigma": self.simulation.tolist(),
                "seeds": self.seeds, "signature_seeds": self.signature_seeds, "sigma": self.total.tolist(),
                "fit_sigma": self.fit.tolist(),
                "min_relative_uncertainty": self.min_relative_uncertainty, "bed_scatter": self.bed_scatter}


def _pooled_by_metric(rows: Sequence[RowResult], stds: Sequence[float | None]) -> np.ndarray:
    """Per row, the root mean square of ``stds`` over the rows of its metric and kind (the
    rows' seed-to-seed spreads pooled); NaN where no row of that metric and kind has one."""
    pooled: dict[tuple[str, str], list[float]] = {}
    for rr, s in zip(rows, stds):
        if s is not None and math.isfinite(s):
            pooled.setdefault((rr.row.metric, rr.row.kind), []).append(s * s)
    return np.array([math.sqrt(float(np.mean(pooled[(rr.row.metric, rr.row.kind)])))
                     if (rr.row.metric, rr.row.kind) in pooled else math.nan for rr in rows])


def switched_spread(baseline: ValidationResult, measured: Sequence[Signature | PairSignature]) -> np.ndarray:
    """Per row, one run's seed-to-seed spread (SI) of the model with the candidates of
    ``measured`` switched on: each setting's :attr:`Signature.spread` (of the runs of several
    seeds it made), their variances averaged per row, then pooled over the rows of each metric
    and kind as :func:`noise_floor` pools the baseline's. Where none of them ran several seeds of
    a metric: the baseline's own spread (``baseline``, a validation of several seeds), else NaN.
    A switched-on effect can be far more chaotic than the baseline (a cohesive soil breaks off in
    clods), and a design run of the calibration is one such run."""
    per_row = _spread([np.asarray(m.spread, dtype=float) ** 2 for m in measured if m.spread is not None])
    if per_row is None:
        per_row = np.full(len(baseline.rows), np.nan)
    out = _pooled_by_metric(baseline.rows, list(per_row))
    own = _pooled_by_metric(baseline.rows, [rr.simulated_std for rr in baseline.rows])
    return np.where(np.isfinite(out), out, own)


def noise_floor(baseline: ValidationResult, min_relative_uncertainty: float = 0.01,
                averaged: int | None = None, bed_scatter: bool = False) -> NoiseFloor:
    """The noise floor of each row of ``baseline`` (a validation run with several seeds; the
    module docstring gives the formula) for a residual that is a mean over ``averaged`` of its
    seeds (default all of them); the seed-to-seed spread is from all of them. A row without a
    per-seed spread takes the pooled one of its metric and kind (0 when no row of that metric
    has one).

    ``bed_scatter``: take each row measured once (no replicates) as one bed of the model
    ``baseline`` ran, whose value scatters about the model's mean as one of its runs does:
    u^2 becomes max(u^2, s^2) -- a stated uncertainty below one run's spread is taken as the
    instrument's alone, one at or above it as covering the bed's own scatter too. (Replicates'
    standard error already holds their beds' scatter.) Always so for the yardstick of the runs
    after a calibration (:attr:`~warpdem.loop.calibrate.Calibration.after_sigma`), where the
    calibrated model stands for the truth; for the trace and the calibration's weights where
    :func:`~warpdem.loop.loop.close_loop` is given ``bed_scatter``."""
    rows = baseline.rows
    sim = np.nan_to_num(_pooled_by_metric(rows, [rr.simulated_std for rr in rows]), nan=0.0)
    meas = _measurement_sigma(rows)
    n = max(1, len(baseline.seeds) if averaged is None else int(averaged))
    floor = np.array([min_relative_uncertainty * abs(rr.row.value) for rr in rows])
    once = np.array([bed_scatter and not rr.row.replicates for rr in rows], dtype=bool)
    u = np.where(once, np.maximum(meas, sim), meas)
    total = np.sqrt(u**2 + sim**2 / n + floor**2)
    total[total == 0] = 1e-300  # a measured 0 with no uncertainty anywhere: weighs without bound
    return NoiseFloor(meas, sim, n, total, min_relative_uncertainty, bed_scatter=bool(bed_scatter))


# --------------------------------------------------------------------------------------------
# signatures
# --------------------------------------------------------------------------------------------


ONE_AT_A_TIME, MORRIS = "one-at-a-time", "morris"
"""How a signature was made (:attr:`Signature.method`): each parameter at its levels, the others
at the scene's values (a candidate of one parameter), or Morris elementary effects over a box (a
candidate of two or more)."""

SENSITIVITY_TRAJECTORIES = 2
"""Default number of Morris trajectories r of a candidate of two or more parameters (at least 2:
sigma needs two elementary effects of each parameter)."""
MORRIS_LEVELS = 4
"""Grid levels per parameter of the Morris design: the box's ends and two between; a step is
MORRIS_LEVELS / (2 (MORRIS_LEVELS - 1)) = 2/3 of the box."""
MORRIS_SEED = 0
"""Seed of the Morris sampler: the same design, so the same run folders, on every call."""
MORRIS_CURVED = 0.5
"""sigma / mu* at or above which a parameter's elementary effects on a row change across the box
more than a monotonic, nearly linear effect's do: the parameter acts with the others or
non-linearly (Morris cannot tell which)."""


def check_sensitivity_trajectories(value: Any) -> int:
    """``value`` as the number of Morris trajectories; :class:`ConfigError` naming the key, the
    value and the range where it is not a whole number >= 2."""
    return check_whole("sensitivity_trajectories", value, 2,
                       why="two elementary effects of each parameter at the least, for sigma")


@dataclass
class Signature:
    """How ``candidate`` moves every row: ``slopes[i, j]`` = d simulated(row i) / d parameter j
    (SI per parameter unit; NaN where a run gave no value), from ``base`` (the scene's values)
    through ``levels`` (parameter -> the values run). ``runs``: the run folders.

    ``method`` :data:`ONE_AT_A_TIME`: ``deltas`` holds each row's change at each level and
    ``origins`` each row's own value (a condition may set the key itself), from which
    :meth:`response` draws a curve. ``method`` :data:`MORRIS` (a candidate of two or more
    parameters): the slopes are Morris's mu, the mean elementary effect over the box from
    ``base`` to ``levels[name][0]`` (the farthest level) of each parameter, converted from
    SALib's fraction of the box to SI per parameter unit; ``mu_star`` (mean absolute effect) and
    ``sigma`` (their standard deviation) beside them, in the same units; ``design`` the points
    run (r (k + 1) of them for r ``trajectories`` of k parameters) and ``design_values`` each
    row's value there (rows x points, mean over the seeds; None where a run gave none)."""

    candidate: Candidate
    base: dict[str, float]
    levels: dict[str, list[float]]
    slopes: np.ndarray
    runs: list[str] = field(default_factory=list)
    deltas: dict[str, list[list[float | None]]] = field(default_factory=dict)
    origins: list[dict[str, float]] = field(default_factory=list)
    method: str = ONE_AT_A_TIME
    mu_star: np.ndarray | None = None
    sigma: np.ndarray | None = None
    design: list[dict[str, float]] = field(default_factory=list)
    design_values: list[list[float | None]] = field(default_factory=list)
    trajectories: int = 0
    spread: np.ndarray | None = None
    """Per row, one run's seed-to-seed spread (SI) with the candidate switched on: the root mean
    square over the settings run of their spread over the seeds (NaN where no setting gave a
    row two seeds' values)."""

    def response(self, i: int, name: str, value: float) -> float:
        """Row ``i``'s simulated change when parameter ``name`` is at ``value`` (the others at
        the scene's values): through (the row's own value, 0) and the levels run -- a quadratic
        through three points within the range they span; beyond it a line, the tangent of the
        outermost quadratic at the outermost point (an effect is not extrapolated by its
        curvature; the tangent and not the chord, so that the curve's slope is continuous and a
        fit along it finds no false optimum at a level); a line through both points where only
        one level gave a value; NaN where none did. A Morris signature has no such curve
        (nothing was run one parameter at a time): :class:`ValueError`."""
        return float(self._responses(i, name, np.array([float(value)]))[0])

    def _responses(self, i: int, name: str, values: np.ndarray) -> np.ndarray:
        """:meth:`response` of row ``i`` at each of ``values``."""
        if self.method == MORRIS:
            raise ValueError(f"{self.candidate.name}: a Morris signature has no one-at-a-time response curve; its "
                             f"change is its slopes times the parameter change (change_at)")
        own = self.origins[i][name] if self.origins else self.base[name]
        pts = sorted({(0.0, 0.0), *((lv - own, d[i]) for lv, d in zip(self.levels[name], self.deltas[name])
                                    if d[i] is not None and lv != own)})
        x = np.asarray(values, dtype=float) - own
        if len(pts) < 2:
            return np.full(x.shape, np.nan)
        xs, ys = np.array([p[0] for p in pts]), np.array([p[1] for p in pts])
        if len(xs) == 2:
            return ys[0] + (ys[1] - ys[0]) * (x - xs[0]) / (xs[1] - xs[0])
        quads = [np.polyfit(xs[j:j + 3], ys[j:j + 3], 2) for j in range(len(xs) - 2)]
        j = np.clip(np.searchsorted(xs, x) - 1, 0, len(xs) - 3)
        out = np.choose(j, [np.polyval(q, x) for q in quads])
        for end, q, side in ((xs[0], quads[0], x <= xs[0]), (xs[-1], quads[-1], x >= xs[-1])):
            out = np.where(side, np.polyval(q, end) + np.polyval(np.polyder(q), end) * (x - end), out)
        return out

    def curve(self, name: str, changes: np.ndarray) -> np.ndarray:
        """Every row's simulated change (SI) when parameter ``name`` alone changes by each of
        ``changes`` (its unit) from the scene's value: shape (changes, rows), from the
        :meth:`response` curves; NaN where a row has no signature."""
        b = self.base[name]
        c = np.asarray(changes, dtype=float).reshape(-1)
        out = np.empty((len(c), self.slopes.shape[0]))
        for i in range(out.shape[1]):
            at = self._responses(i, name, np.concatenate([[b], b + c]))
            out[:, i] = at[1:] - at[0]
        return out

    def change_at(self, change: Sequence[float]) -> np.ndarray:
        """Per row, the change of the simulated value (SI) when the parameters change by ``change``
        (per parameter, its unit) from the scene's values: one at a time, the sum over the
        parameters of each one's :meth:`curve` (a candidate of one parameter: its curve); a
        Morris signature, its slopes (mean elementary effects over the box) times the change.
        NaN where a row has no signature."""
        c = np.asarray(change, dtype=float).reshape(-1)
        return self.grid(c[None, :])[0]

    def grid(self, changes: np.ndarray) -> np.ndarray:
        """:meth:`change_at` at each row of ``changes`` (settings x parameters): shape
        (settings, rows)."""
        c = np.asarray(changes, dtype=float).reshape(-1, len(self.candidate.names))
        if self.method == MORRIS:
            return c @ np.asarray(self.slopes, dtype=float).T
        out = np.zeros((len(c), self.slopes.shape[0]))
        for j, name in enumerate(self.candidate.names):
            values, where = np.unique(c[:, j], return_inverse=True)
            out += self.curve(name, values)[where.reshape(-1)]
        return out

    def morris_step(self) -> np.ndarray:
        """A Morris signature's step per parameter (SI, its unit): 2/3 of the box (with
        :data:`MORRIS_LEVELS` = 4), the parameter change of each elementary effect."""
        frac = MORRIS_LEVELS / (2.0 * (MORRIS_LEVELS - 1))
        return np.array([frac * abs(self.levels[n][0] - self.base[n]) for n in self.candidate.names])

    def interplay(self, noise: NoiseFloor, rows: Sequence[int]) -> dict[str, dict[str, Any]]:
        """What Morris says of each parameter of a Morris signature over ``rows``, against the
        seed noise of one elementary effect (sqrt(2 / m) s / step: two points of m seeds each,
        ``noise.simulation`` s, taken as independent, an upper bound since the seeds are paired):
        ``moves``, the rows where mu* exceeds twice that noise; ``curved``, those of them where
        sigma / mu* >= :data:`MORRIS_CURVED` and sigma too exceeds twice the noise (the effect
        changes across the box: the parameter acts with the others or non-linearly);
        ``median_ratio``, the median sigma / mu* over the rows it moves (None where none)."""
        if self.method != MORRIS or self.mu_star is None or self.sigma is None:
            return {}
        step = self.morris_step()
        m = max(1, noise.signature_seeds)
        out: dict[str, dict[str, Any]] = {}
        for j, name in enumerate(self.candidate.names):
            moves, curved, ratios = [], [], []
            for i in rows:
                ms, sg = float(self.mu_star[i, j]), float(self.sigma[i, j])
                ee_noise = math.sqrt(2.0 / m) * float(noise.simulation[i]) / step[j]
                if not (math.isfinite(ms) and math.isfinite(sg)) or not ms > 2.0 * ee_noise:
                    continue
                moves.append(i)
                ratios.append(sg / ms)
                if sg >= MORRIS_CURVED * ms and sg > 2.0 * ee_noise:
                    curved.append(i)
            out[name] = {"moves": len(moves), "curved": len(curved),
                         "median_ratio": float(np.median(ratios)) if ratios else None}
        return out

    @staticmethod
    def acts_together(interplay: Mapping[str, Mapping[str, Any]]) -> list[str]:
        """The parameters of an :meth:`interplay` whose effect changes across the box on at
        least half of the rows they move: where the candidate's parameters act on each other or
        non-linearly, and its slopes are a mean over the box, not a constant."""
        return [n for n, v in interplay.items() if v["curved"] and 2 * v["curved"] >= v["moves"]]

    def describe(self) -> dict:
        """JSON-able record."""
        def table(a: np.ndarray) -> list[list[float | None]]:
            return [[None if not math.isfinite(v) else float(v) for v in row] for row in a]

        out = {"candidate": self.candidate.name, "method": self.method, "base": self.base, "levels": self.levels,
               "slopes": table(self.slopes), "deltas": self.deltas, "runs": self.runs,
               "seed_spread": None if self.spread is None else table(self.spread[None, :])[0]}
        if self.method == MORRIS:
            assert self.mu_star is not None and self.sigma is not None
            out.update(mu=out["slopes"], mu_star=table(self.mu_star), sigma=table(self.sigma),
                       trajectories=self.trajectories, levels_per_parameter=MORRIS_LEVELS,
                       box={n: sorted((self.base[n], self.levels[n][0])) for n in self.candidate.names},
                       design=self.design, design_values=self.design_values)
        return out


def _mean_change(switched: RowResult, base: RowResult, picked: Sequence[int]) -> float | None:
    """Mean over the seeds of one row's switched-on value less the baseline's of the same seed
    (``switched.per_seed`` holds the seeds in ``picked``'s order; ``picked`` indexes
    ``base.per_seed``); None where a run gave no value."""
    on = switched.per_seed if switched.per_seed else [switched.simulated]
    changes = []
    for v, j in zip(on, picked):
        b = base.per_seed[j] if base.per_seed else base.simulated
        if v is None or b is None:
            return None
        changes.append(v - b)
    return float(np.mean(changes))


def _used_levels(cand: Candidate, name: str, base_vals: Mapping[str, float]) -> list[float]:
    """The levels of parameter ``name`` a signature runs: the candidate's, with one the scene
    already has replaced by the farther end of the range."""
    lo, hi = cand.bounds()[cand.names.index(name)]
    used = []
    for lv in cand.signature_levels(name):
        if abs(lv - base_vals[name]) <= 1e-9 * (hi - lo):  # the scene already has it: the far end instead
            lv = hi if hi - base_vals[name] >= base_vals[name] - lo else lo
        used.append(lv)
    return used


def _run_setting(data: MeasuredData, cand: Candidate, values: Mapping[str, float], seeds: Sequence[int],
                 runs: list[str], *, scene_set: str, device: str, out_dir: str | os.PathLike,
                 log: Callable[[str], None] | None, variances: list[np.ndarray] | None = None,
                 **validate_options: Any) -> ValidationResult:
    """Every condition with ``cand`` switched on at ``values``, run with the scene's seed and each
    of ``seeds`` (:func:`baseline_with_seeds`); its run folders appended to ``runs``, each row's
    seed-to-seed variance (NaN without two seeds' values) to ``variances``."""
    switched = with_candidate(data, cand, values, scene_set)
    res = baseline_with_seeds(switched, list(seeds), scene_set=scene_set, device=device, out_dir=out_dir,
                              log=log, **validate_options)
    runs += [str(r.out_dir) for r in res.runs]
    if variances is not None:
        variances.append(np.array([np.nan if rr.simulated_std is None else rr.simulated_std**2 for rr in res.rows]))
    return res


def _spread(variances: Sequence[np.ndarray]) -> np.ndarray | None:
    """Per row, the root mean square over the settings of their seed-to-seed spread; None
    without a setting."""
    if not variances:
        return None
    v = np.stack(variances)
    counted = np.isfinite(v).sum(axis=0)
    return np.sqrt(np.where(counted > 0, np.nansum(v, axis=0) / np.maximum(counted, 1), np.nan))


def signature(data: MeasuredData, cand: Candidate, baseline: ValidationResult, *, scene_set: str, device: str,
              out_dir: str | os.PathLike, seeds: Sequence[int] = (), log: Callable[[str], None] | None = None,
              sensitivity_trajectories: int = SENSITIVITY_TRAJECTORIES, **validate_options: Any) -> Signature:
    """Switch ``cand`` on and run every condition (through :func:`validate`, runs in
    ``out_dir/runs``) with the scene's seed and each of ``seeds`` (each one of the baseline's).

    A candidate of one parameter: at each of its levels; per row the change from the baseline
    run of the same seed, averaged over the seeds (the same bed and insertion in both runs of a
    pair, so most of the seed's noise cancels), and the slope through them (method
    :data:`ONE_AT_A_TIME`). A candidate of two or more: SALib's Morris method (method
    :data:`MORRIS`) with ``sensitivity_trajectories`` trajectories over the box from the scene's
    values to each parameter's farthest level (:func:`_morris`). :class:`NotApplicable` where a
    scene cannot take the candidate."""
    check_sensitivity_trajectories(sensitivity_trajectories)
    base_vals = cand.baseline_values(scene_table(data, data.rows[0].condition, scene_set))
    order = list(baseline.seeds)
    missing = [s for s in seeds if s not in order]
    if missing:
        raise ConfigError(f"signature seeds {missing}: not among the baseline's seeds {order}")
    row_base = [cand.baseline_values(scene_table(data, r.condition, scene_set)) for r in data.rows]
    origins = [{k: float(v) for k, v in rb.items()} for rb in row_base]
    runs: list[str] = []
    variances: list[np.ndarray] = []

    def run(values: Mapping[str, float]) -> ValidationResult:
        return _run_setting(data, cand, values, seeds, runs, scene_set=scene_set, device=device, out_dir=out_dir,
                            log=log, variances=variances, **validate_options)

    if len(cand.names) > 1:
        sig = _morris(cand, base_vals, len(data.rows), sensitivity_trajectories, run)
        sig.runs, sig.origins, sig.spread = list(dict.fromkeys(runs)), origins, _spread(variances)
        return sig
    picked = [0, *(order.index(s) for s in seeds)]
    n = len(data.rows)
    slopes = np.full((n, len(cand.names)), np.nan)
    levels: dict[str, list[float]] = {}
    deltas: dict[str, list[list[float | None]]] = {}
    for j, name in enumerate(cand.names):
        used = _used_levels(cand, name, base_vals)
        levels[name] = used
        dy = []
        for lv in used:
            res = run({**base_vals, name: lv})
            dy.append([_mean_change(rr, b, picked) for rr, b in zip(res.rows, baseline.rows)])
        deltas[name] = dy
        for i in range(n):
            # each row from its own condition's value (a condition may set the key itself)
            own = row_base[i][name]
            pts = [(lv - own, d[i]) for lv, d in zip(used, dy) if d[i] is not None and lv != own]
            if pts:
                xs = np.array([p[0] for p in pts])
                ys = np.array([p[1] for p in pts])
                slopes[i, j] = float(np.dot(xs, ys) / np.dot(xs, xs))
    return Signature(cand, base_vals, levels, slopes, list(dict.fromkeys(runs)), deltas, origins,
                     spread=_spread(variances))


def _morris(cand: Candidate, base_vals: Mapping[str, float], n: int, trajectories: int,
            run: Callable[[Mapping[str, float]], ValidationResult]) -> Signature:
    """The Morris signature of a candidate of k >= 2 parameters: the box of each parameter from
    the scene's value to its farthest level (:func:`_used_levels`), ``trajectories`` r
    trajectories of SALib's sampler on a grid of :data:`MORRIS_LEVELS` levels (seed
    :data:`MORRIS_SEED`), r (k + 1) points each ``run`` once (a point met twice is run once).
    Per row the point's value is the mean over the seeds (the points share their seeds, so an
    elementary effect, a difference of two points, loses most of the seed's noise as a pair of
    one-at-a-time runs does); SALib's mu, mu* and sigma, which it gives per fraction of the box,
    divided by the box's width: SI per parameter unit. A row without a value at any point has
    NaN."""
    try:
        from SALib.analyze import morris as morris_analyze
        from SALib.sample import morris as morris_sample
    except ImportError:
        raise ImportError(f"{cand.name}: a candidate of two or more parameters needs SALib for its Morris signature "
                          f"(pip install 'warpdem[loop]')") from None

    names = cand.names
    far = {name: max(_used_levels(cand, name, base_vals), key=lambda lv, b=base_vals[name]: abs(lv - b))
           for name in names}
    lo = np.array([min(base_vals[k], far[k]) for k in names])
    hi = np.array([max(base_vals[k], far[k]) for k in names])
    width = hi - lo
    # the unit box: the grid's ends are then the box's ends exactly, inside the parameters' ranges
    unit = {"num_vars": len(names), "names": list(names), "bounds": [[0.0, 1.0]] * len(names)}
    X = morris_sample.sample(unit, trajectories, num_levels=MORRIS_LEVELS, seed=MORRIS_SEED)
    design: list[dict[str, float]] = []
    values = np.full((n, len(X)), np.nan)
    done: dict[tuple[float, ...], ValidationResult] = {}
    for p, u in enumerate(X):
        point = {k: float(lo[j] if u[j] <= 0.0 else hi[j] if u[j] >= 1.0 else lo[j] + u[j] * width[j])
                 for j, k in enumerate(names)}
        design.append(point)
        key = tuple(point[k] for k in names)
        if key not in done:
            done[key] = run(point)
        for i, rr in enumerate(done[key].rows):
            if rr.simulated is not None:
                values[i, p] = rr.simulated
    k = len(names)
    mu, mu_star, sigma = (np.full((n, k), np.nan) for _ in range(3))
    for i in range(n):
        if not np.all(np.isfinite(values[i])):
            continue
        si = morris_analyze.analyze(unit, X, values[i], num_levels=MORRIS_LEVELS, seed=MORRIS_SEED)
        mu[i] = np.asarray(si["mu"], dtype=float) / width
        mu_star[i] = np.asarray(si["mu_star"], dtype=float) / width
        sigma[i] = np.asarray(si["sigma"], dtype=float) / width
    return Signature(cand, dict(base_vals), {k: [far[k]] for k in names}, mu, method=MORRIS, mu_star=mu_star,
                     sigma=sigma, design=design,
                     design_values=[[None if not math.isfinite(v) else float(v) for v in row] for row in values],
                     trajectories=trajectories)


NOT_APPLICABLE, REFUSED = "not applicable", "the scene refuses it"
"""How a skipped candidate's reason starts (:func:`signature_or_skip`)."""


def signature_or_skip(data: MeasuredData, cand: Candidate, baseline: ValidationResult,
                      **options: Any) -> Signature | str:
    """:func:`signature` with ``options``, or why the candidate is skipped:
    ``"not applicable: ..."`` (:class:`NotApplicable`) or ``"the scene refuses it: ..."`` (a
    scene that refuses the setting, e.g. a law that needs other keys). A bad
    ``sensitivity_trajectories`` is raised, not taken for a scene's refusal."""
    check_sensitivity_trajectories(options.get("sensitivity_trajectories", SENSITIVITY_TRAJECTORIES))
    try:
        return signature(data, cand, baseline, **options)
    except NotApplicable as exc:
        return f"{NOT_APPLICABLE}: {exc}"
    except ConfigError as exc:
        return f"{REFUSED}: {exc}"


PAIR_CANDIDATES = 5
"""Default number of candidates, those that explain most of the residual on their own, whose
pairs are run together (:func:`interacting_pair`): how two effects act on each other is measured,
not assumed additive."""


def check_pair_candidates(value: Any) -> int:
    """``value`` as the number of candidates whose pairs are run together; :class:`ConfigError`
    naming the key, the value and the range where it is not a whole number >= 0."""
    return check_whole("pair_candidates", value, 0, why="0: no pair is run together")


def check_bed_scatter(value: Any) -> bool:
    """``value`` as the ``bed_scatter`` switch; :class:`ConfigError` naming the key and the
    value where it is not true or false."""
    if not isinstance(value, (bool, np.bool_)):
        raise ConfigError(f"bed_scatter = {value!r}: must be true or false (whether a row measured once counts "
                          f"the scatter of the one bed it was measured on)")
    return bool(value)


@dataclass
class PairSignature:
    """Two one-parameter candidates switched on together, how they act on each other measured:
    their signatures, the ``corner`` setting run (each at its farthest level; names
    ``"<candidate>.<parameter>"``) and per row ``corner_delta``, the change measured there from
    the baseline (SI; NaN where a run gave no value). Derived: per row the ``interaction``, that
    change less the two signatures' changes at the corner.

    Between the scene's values and the corner the pair's change is the two response curves plus
    the interaction scaled bilinearly, ``interaction * (c_a / L_a) (c_b / L_b)`` for changes c
    and corner changes L (the two-factor interaction term of a 2^2 factorial): one setting more
    per pair, exact where the effects act additively or their interaction is bilinear."""

    first: Signature
    second: Signature
    corner: dict[str, float]
    corner_delta: np.ndarray
    runs: list[str] = field(default_factory=list)
    spread: np.ndarray | None = None
    """Per row, one run's seed-to-seed spread (SI) at the corner (NaN without two seeds' values)."""

    def __post_init__(self) -> None:
        from .candidates import combined

        self.candidate = combined(self.first.candidate, self.second.candidate)
        self.base = {f"{g.candidate.name}.{k}": v for g in (self.first, self.second) for k, v in g.base.items()}
        at = self.corner_change
        self.interaction = self.corner_delta - self.first.change_at(at[:1]) - self.second.change_at(at[1:])
        self.slopes = np.concatenate([self.first.slopes, self.second.slopes], axis=1)
        self.slopes[~np.isfinite(self.interaction)] = np.nan
        self.method = "pair"

    @property
    def corner_change(self) -> np.ndarray:
        """The corner's change from the scene's values, per parameter (first's, then second's)."""
        return np.array([self.corner[k] - self.base[k] for k in self.candidate.names])

    def grid(self, changes: np.ndarray) -> np.ndarray:
        """The pair's change of every row at each row of ``changes`` (settings x 2): shape
        (settings, rows)."""
        c = np.asarray(changes, dtype=float).reshape(-1, 2)
        u = c / self.corner_change
        return (self.first.grid(c[:, :1]) + self.second.grid(c[:, 1:])
                + (u[:, 0] * u[:, 1])[:, None] * self.interaction[None, :])

    def change_at(self, change: Sequence[float]) -> np.ndarray:
        """The pair's change of every row at ``change`` (first's parameter, then second's)."""
        return self.grid(np.asarray(change, dtype=float)[None, :])[0]

    def describe(self) -> dict:
        """JSON-able record."""
        def values(a: np.ndarray) -> list[float | None]:
            return [None if not math.isfinite(v) else float(v) for v in a]

        return {"candidate": self.candidate.name, "method": self.method, "corner": self.corner,
                "corner_delta": values(self.corner_delta), "interaction": values(self.interaction), "runs": self.runs,
                "seed_spread": None if self.spread is None else values(self.spread)}


def interacting_pair(data: MeasuredData, first: Signature, second: Signature, baseline: ValidationResult, *,
                     scene_set: str, device: str, out_dir: str | os.PathLike, seeds: Sequence[int] = (),
                     log: Callable[[str], None] | None = None, **validate_options: Any) -> PairSignature:
    """Run ``first`` and ``second`` (one-parameter signatures) switched on together at the corner
    of their farthest levels, every condition with the scene's seed and each of ``seeds`` (as a
    signature's level is run); the :class:`PairSignature` of the change measured there."""
    from .candidates import combined

    cand = combined(first.candidate, second.candidate)
    corner = {f"{g.candidate.name}.{k}": max(lvs, key=lambda lv, b=g.base[k]: abs(lv - b))
              for g in (first, second) for k, lvs in g.levels.items()}
    runs: list[str] = []
    variances: list[np.ndarray] = []
    res = _run_setting(data, cand, corner, seeds, runs, scene_set=scene_set, device=device, out_dir=out_dir,
                       log=log, variances=variances, **validate_options)
    order = list(baseline.seeds)
    picked = [0, *(order.index(s) for s in seeds)]
    measured = np.array([np.nan if (d := _mean_change(rr, b, picked)) is None else d
                         for rr, b in zip(res.rows, baseline.rows)])
    return PairSignature(first, second, corner, measured, list(dict.fromkeys(runs)), _spread(variances))


# --------------------------------------------------------------------------------------------
# the fit and the ranking
# --------------------------------------------------------------------------------------------


@dataclass
class CandidateFit:
    """The weighted least-squares fit of -residual on one candidate's signature (the module
    docstring defines each number). ``change``: the parameter change the fit asks for (per
    parameter, its unit), ``change_std`` its standard error, ``implied``: base + change."""

    candidate: str
    n: int
    k: int
    change: list[float]
    change_std: list[float]
    implied: list[float]
    in_range: bool
    ssr0: float
    ssr: float
    explained_fraction: float
    f_pvalue: float
    chi2_pvalue: float
    aic: float
    aic0: float
    bic: float
    bic0: float
    explains: bool = False
    significant: bool = False
    """Both p-values below the bound (:func:`rank`), in range or not."""
    rank: int = 0
    why: str | None = None
    backend: str = "numpy"

    @property
    def delta_bic(self) -> float:
        """BIC of the null minus this fit's (positive: the candidate is worth its parameters)."""
        return self.bic0 - self.bic

    @property
    def delta_aic(self) -> float:
        """AIC of the null minus this fit's."""
        return self.aic0 - self.aic

    @property
    def reduced_chi2(self) -> float:
        """SSR / (n - k): about 1 when what is left is noise."""
        return self.ssr / max(1, self.n - self.k)

    @property
    def left_pvalue(self) -> float:
        """Chi-square p-value of what the fit leaves (SSR on n - k degrees of freedom, sigma
        taken as known): small when more than noise is left -- another effect, or a noise floor
        that is too low."""
        from scipy import stats

        return float(stats.chi2.sf(self.ssr, max(1, self.n - self.k))) if math.isfinite(self.ssr) else math.nan

    def describe(self) -> dict:
        """JSON-able record."""
        d = dataclasses.asdict(self)
        d.update(delta_aic=self.delta_aic, delta_bic=self.delta_bic, reduced_chi2=self.reduced_chi2,
                 left_pvalue=self.left_pvalue)
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


def _llf(ssr: float, n: int, w: np.ndarray) -> float:
    """Gaussian log-likelihood of a weighted fit with residual sum of squares ``ssr`` over ``n``
    rows of weights ``w``, the scale estimated (statsmodels' WLS definition)."""
    return float(-n / 2 * (math.log(2 * math.pi * ssr / n) + 1) + 0.5 * np.sum(np.log(w)))


def _wls(y: np.ndarray, X: np.ndarray, w: np.ndarray) -> dict[str, Any]:
    """WLS without intercept: params, bse, ssr, F p-value (all params 0), llf, aic, bic and the
    null's llf (statsmodels where installed, else numpy with the same definitions)."""
    from scipy import stats

    n, k = X.shape
    try:
        import statsmodels.api as sm
    except ImportError:
        sm = None
    if sm is not None:
        model = sm.WLS(y, X, weights=w)
        res = model.fit()
        llf0 = float(model.loglike(np.zeros(k)))
        return {"params": np.asarray(res.params), "bse": np.asarray(res.bse), "ssr": float(res.ssr),
                "f_pvalue": float(res.f_pvalue) if n > k else float("nan"), "llf": float(res.llf),
                "aic": float(res.aic), "bic": float(res.bic), "llf0": llf0, "backend": "statsmodels"}
    sw = np.sqrt(w)
    Xw, yw = X * sw[:, None], y * sw
    params, *_ = np.linalg.lstsq(Xw, yw, rcond=None)
    resid = yw - Xw @ params
    ssr = float(resid @ resid)
    ssr0 = float(yw @ yw)
    dof = n - k
    scale = ssr / dof if dof > 0 else float("nan")
    cov = scale * np.linalg.pinv(Xw.T @ Xw)
    bse = np.sqrt(np.diag(cov))
    fval = ((ssr0 - ssr) / k) / scale if dof > 0 and scale > 0 else float("nan")
    fp = float(stats.f.sf(fval, k, dof)) if math.isfinite(fval) else float("nan")
    llf = _llf(ssr, n, w)
    return {"params": params, "bse": bse, "ssr": ssr, "f_pvalue": fp, "llf": llf, "aic": -2 * llf + 2 * k,
            "bic": -2 * llf + math.log(n) * k, "llf0": _llf(ssr0, n, w), "backend": "numpy"}


def _partial_f(ssr_small: float, ssr_large: float, n: int, k_small: int, k_large: int) -> float:
    """p-value of the partial F-test of a fit of ``k_large`` parameters (SSR ``ssr_large``)
    against one nested in it of ``k_small`` (``ssr_small``), over ``n`` rows."""
    from scipy import stats

    dof = n - k_large
    fval = ((ssr_small - ssr_large) / (k_large - k_small)) / (ssr_large / dof) if ssr_large > 0 else math.inf
    return float(stats.f.sf(max(fval, 0.0), k_large - k_small, dof))


def _unfitted(name: str, n: int, k: int, ssr0: float, why: str) -> CandidateFit:
    nan = float("nan")
    return CandidateFit(name, n, k, [nan] * k, [nan] * k, [nan] * k, False, ssr0, ssr0, 0.0, nan, nan, nan, nan,
                        nan, nan, why=why)


def _candidate_fit(name: str, y: np.ndarray, w: np.ndarray, f: Mapping[str, Any], base: Sequence[float],
                   bounds: Sequence[tuple[float, float]]) -> CandidateFit:
    """The :class:`CandidateFit` of a weighted fit ``f`` (:func:`_wls`: its ``params`` the
    changes, ``bse``, ``ssr``, ``backend``) of ``y`` with weights ``w`` against the null
    (nothing switched on: the weighted sum of ``y`` squared), whether or not ``f`` was fitted on
    ``y`` itself (a fit linearised about an optimum is fitted on its working response)."""
    from scipy import stats

    n, k = len(y), len(f["params"])
    ssr0, ssr = float(np.sum(w * y * y)), float(f["ssr"])
    llf, llf0 = _llf(max(ssr, 1e-300), n, w), _llf(ssr0, n, w)
    change = [float(v) for v in f["params"]]
    implied = [b + c for b, c in zip(base, change)]
    return CandidateFit(
        candidate=name, n=n, k=k, change=change, change_std=[float(v) for v in f["bse"]], implied=implied,
        in_range=all(lo <= v <= hi for v, (lo, hi) in zip(implied, bounds)) if bounds else True, ssr0=ssr0,
        ssr=ssr, explained_fraction=1.0 - ssr / ssr0 if ssr0 > 0 else 0.0,
        f_pvalue=_partial_f(ssr0, ssr, n, 0, k), chi2_pvalue=float(stats.chi2.sf(max(ssr0 - ssr, 0.0), k)),
        aic=-2 * llf + 2 * k, aic0=-2 * llf0, bic=-2 * llf + math.log(n) * k, bic0=-2 * llf0, backend=f["backend"])


def fit_candidate(name: str, residual: np.ndarray, sigma: np.ndarray, slopes: np.ndarray,
                  base: Sequence[float] = (), bounds: Sequence[tuple[float, float]] = ()) -> CandidateFit:
    """Fit -``residual`` on the columns of ``slopes`` (rows where any is NaN, or the residual is,
    dropped) with weights 1/``sigma``^2: a candidate whose effect is linear in its parameters;
    ``base`` and ``bounds`` give the implied values and whether they lie in the physical range
    (default: base 0, unbounded)."""
    slopes = np.asarray(slopes, dtype=float).reshape(len(residual), -1)
    k = slopes.shape[1]
    ok = np.isfinite(residual) & np.all(np.isfinite(slopes), axis=1) & np.isfinite(sigma) & (sigma > 0)
    y = -np.asarray(residual, dtype=float)[ok]
    X = slopes[ok]
    w = 1.0 / np.asarray(sigma, dtype=float)[ok] ** 2
    n = int(ok.sum())
    if n <= k or not np.any(X):
        return _unfitted(name, n, k, float(np.sum(w * y * y)),
                         "too few rows with a signature" if n <= k else "its signature is zero")
    return _candidate_fit(name, y, w, _wls(y, X, w), list(base) or [0.0] * k, bounds)


def fit_signature(sig: Signature, residual: np.ndarray, sigma: np.ndarray, rows: Sequence[int]) -> CandidateFit:
    """The candidate of ``sig`` fitted along its response curve (:meth:`Signature.change_at`),
    not along its slopes: an effect that saturates, turns or grows faster than linearly is fitted
    where it acts (:func:`_fit_along`)."""
    return _fit_along([sig], residual, sigma, rows)


def fit_pair(a: Signature, b: Signature, residual: np.ndarray, sigma: np.ndarray, rows: Sequence[int]) -> CandidateFit:
    """Two candidates switched on together: the sum of their response curves, fitted as
    :func:`fit_signature` fits one. Named ``"a + b"``; ``change``, ``implied`` and the ranges are
    a's parameters, then b's."""
    return _fit_along([a, b], residual, sigma, rows)


GRID_POINTS = 20_000
"""Settings of the parameters over their physical ranges at which a fit's weighted residual is
evaluated before the local search (per candidate fitted together, the k-th root of it per
parameter; at most 201 per parameter)."""


def _fit_rows(sigs: Sequence[Signature], residual: np.ndarray, sigma: np.ndarray, rows: Sequence[int]) -> np.ndarray:
    """The rows of ``rows`` a fit of ``sigs`` uses: a residual, a positive sigma and every
    signature's slopes finite."""
    r = np.asarray(list(rows), dtype=int)
    ok = np.isfinite(residual[r]) & np.isfinite(sigma[r]) & (sigma[r] > 0)
    for g in sigs:
        ok &= np.all(np.isfinite(g.slopes[r]), axis=1)
    return r[ok]


def _fit_along(sigs: Sequence[Signature], residual: np.ndarray, sigma: np.ndarray, rows: Sequence[int],
               starts: Sequence[Sequence[float]] = ()) -> CandidateFit:
    """Weighted nonlinear least squares of -residual on the sum of the signatures' response
    curves (:meth:`Signature.change_at`) over the parameters' physical ranges: the weighted
    residual on a grid over the ranges (:data:`GRID_POINTS`), then scipy's bounded least squares
    from the best grid point and from each of ``starts`` (changes from the scene's values), the
    best kept: its changes and its SSR are the optimum's own. Where the optimum lies on a bound
    that the residual pushes against, the fit linearised there (Gauss-Newton) steps beyond it:
    ``implied`` is then what the residual asks for, ``in_range`` False, and the SSR is of that
    step along the local slopes. Standard errors: Gauss-Newton's, s^2 (J^T W J)^-1 with
    s^2 = SSR / (n - k) (infinite for a parameter that moves no row at the optimum)."""
    import itertools

    from scipy import optimize

    label = " + ".join(g.candidate.name for g in sigs)
    base = np.array([g.base[k] for g in sigs for k in g.candidate.names], dtype=float)
    bounds = [bd for g in sigs for bd in g.candidate.bounds()]
    lo, hi = (np.array(v, dtype=float) - base for v in zip(*bounds))
    cuts = np.cumsum([0, *(len(g.candidate.names) for g in sigs)])
    use = _fit_rows(sigs, residual, sigma, rows)
    y = -residual[use]
    w = 1.0 / sigma[use] ** 2
    K = int(cuts[-1])
    if len(use) <= K:
        return _unfitted(label, len(use), K, float(np.sum(w * y * y)), "too few rows with a signature")
    if not all(np.any(g.slopes[use]) for g in sigs):
        return _unfitted(label, len(use), K, float(np.sum(w * y * y)), "its signature is zero")

    def model(c: np.ndarray) -> np.ndarray:
        return sum(g.change_at(c[cuts[i]:cuts[i + 1]])[use] for i, g in enumerate(sigs))

    # the grid: each signature on its own grid, combined by broadcasting
    per_sig = max(5, int(round(GRID_POINTS ** (1.0 / len(sigs)))))
    changes, preds = np.zeros((1, 0)), np.zeros((1, len(use)))
    for i, g in enumerate(sigs):
        k = cuts[i + 1] - cuts[i]
        m = min(201, max(3, int(round(per_sig ** (1.0 / k)))))
        axes = [np.linspace(lo[j], hi[j], m) for j in range(cuts[i], cuts[i + 1])]
        grid = np.array(list(itertools.product(*axes)))
        pg = g.grid(grid)[:, use]
        changes = np.concatenate([np.repeat(changes, len(grid), axis=0), np.tile(grid, (len(changes), 1))], axis=1)
        preds = (preds[:, None, :] + pg[None, :, :]).reshape(-1, len(use))
    ssr_grid = np.sum(w * (y - preds) ** 2, axis=1)
    x0s = [changes[int(np.argmin(ssr_grid))], *(np.clip(np.asarray(s, dtype=float), lo, hi) for s in starts)]
    sw = np.sqrt(w)
    width = np.where(hi > lo, hi - lo, 1.0)
    best = None
    for x0 in x0s:
        got = optimize.least_squares(lambda c: sw * (y - model(c)), x0, bounds=(lo, hi), x_scale=width,
                                     diff_step=1e-6, method="trf")
        if best is None or got.cost < best.cost:
            best = got
    assert best is not None
    c = best.x
    left = y - model(c)
    jac = -best.jac / sw[:, None]  # d model / d change per row, at c
    # a bound the residual pushes against: the gradient of the weighted SSR, -2 J^T W left, points out
    # of the range
    descent = jac.T @ (w * left)
    pushed = ((c <= lo + 1e-6 * width) & (descent < 0)) | ((c >= hi - 1e-6 * width) & (descent > 0))
    jw = jac * sw[:, None]
    info = np.linalg.pinv(jw.T @ jw)  # Gauss-Newton: (J^T W J)^-1, pseudo-inverse where a column is flat
    step = c + info @ descent if np.any(pushed) else c
    ssr = float(np.sum(w * (left - jac @ (step - c)) ** 2))
    dof = len(use) - K
    var = np.diag(info) * ssr / dof
    flat = ~np.any(jw != 0.0, axis=0)
    bse = np.where(flat, math.inf, np.sqrt(np.maximum(var, 0.0)))
    return _candidate_fit(label, y, w, {"params": step, "bse": bse, "ssr": ssr, "backend": "scipy"}, list(base),
                          bounds)


def fit_added(first: Signature, other: Signature, residual: np.ndarray, sigma: np.ndarray,
              rows: Sequence[int]) -> CandidateFit:
    """What candidate ``other`` adds to a model that has ``first``: the joint fit of both
    (:func:`_fit_along`, started also from ``first``'s own optimum with ``other`` off) against
    ``first`` alone over the same rows (nested fits) -- the partial F-test of ``other``'s
    parameters, the chi-square p-value of the fall in the weighted residual, and AIC/BIC of the
    joint fit beside ``first``'s. The returned fit's ``explained_fraction`` is of what ``first``
    leaves; ``change``/``implied`` are ``other``'s."""
    from scipy import stats

    c = other.candidate
    k1, k2 = len(first.candidate.names), len(c.names)
    both = _fit_rows([first, other], residual, sigma, rows)
    alone = _fit_along([first], residual, sigma, both)
    if alone.why is not None or len(both) <= k1 + k2 or not np.any(other.slopes[both]):
        return _unfitted(c.name, len(both), k2, alone.ssr, "too few rows, or its signature is zero")
    base1 = [first.base[k] for k in first.candidate.names]
    start = [*(np.array(alone.implied) - np.array(base1)), *([0.0] * k2)]
    joint = _fit_along([first, other], residual, sigma, both, starts=[start])
    ssr1, ssr = alone.ssr, joint.ssr
    n = len(both)
    return CandidateFit(
        candidate=c.name, n=n, k=k2, change=joint.change[k1:], change_std=joint.change_std[k1:],
        implied=joint.implied[k1:], in_range=all(lo <= v <= hi for v, (lo, hi) in zip(joint.implied[k1:], c.bounds())),
        ssr0=ssr1, ssr=ssr, explained_fraction=1.0 - ssr / ssr1 if ssr1 > 0 else 0.0,
        f_pvalue=_partial_f(ssr1, ssr, n, k1, k1 + k2), chi2_pvalue=float(stats.chi2.sf(max(ssr1 - ssr, 0.0), k2)),
        aic=joint.aic, aic0=alone.aic, bic=joint.bic, bic0=alone.bic, backend=joint.backend)


def rank(fits: Sequence[CandidateFit], alpha: float = 0.05) -> list[CandidateFit]:
    """Mark which fits explain the residual beyond noise (both p-values below ``alpha`` / the
    number of fits, implied values in range) and order them: those first, then by the fall in
    BIC; sets ``rank`` (1 = best) and ``why`` for those that do not."""
    m = max(1, len(fits))
    cut = alpha / m
    for fit in fits:
        if fit.why is not None and not math.isfinite(fit.f_pvalue):
            fit.explains = fit.significant = False
            continue
        reasons = []
        if not (fit.f_pvalue < cut):
            reasons.append(f"F-test p = {fit.f_pvalue:.3g} >= {cut:.3g}")
        if not (fit.chi2_pvalue < cut):
            reasons.append(f"chi-square p = {fit.chi2_pvalue:.3g} >= {cut:.3g} (the fall is within the noise)")
        fit.significant = not reasons
        if not fit.in_range:
            reasons.append("the implied value lies outside the physical range")
        fit.explains = not reasons
        fit.why = "; ".join(reasons) or None

    def key(f: CandidateFit) -> tuple:
        db = f.delta_bic if math.isfinite(f.delta_bic) else -math.inf
        return (not f.explains, -db)

    ordered = sorted(fits, key=key)
    for i, f in enumerate(ordered):
        f.rank = i + 1
    return ordered


# --------------------------------------------------------------------------------------------
# the trace
# --------------------------------------------------------------------------------------------


@dataclass
class Trace:
    """What :func:`trace` found: the baseline validation, the noise floor, the rows fitted, each
    candidate's signature and fit, ranked, and candidates that could not be switched on."""

    baseline: ValidationResult
    noise: NoiseFloor
    rows: list[int]
    signatures: dict[str, Signature]
    ranking: list[CandidateFit]
    skipped: dict[str, str] = field(default_factory=dict)
    alpha: float = 0.05
    with_best: list[CandidateFit] = field(default_factory=list)
    """With the best candidate in the model, what each other one adds (:func:`fit_added`), ranked."""
    pairs: list[CandidateFit] = field(default_factory=list)
    """Where no single candidate explains the residual: every two switched on together
    (:func:`fit_pair`), ranked (their own Bonferroni bound, over the pairs)."""
    interacting: list[CandidateFit] = field(default_factory=list)
    """The pairs of the candidates that explain most on their own, run together
    (:func:`interacting_pair`) and fitted with their interaction, ranked (their own Bonferroni
    bound, over these pairs)."""
    pair_signatures: dict[str, PairSignature] = field(default_factory=dict)
    """The :class:`PairSignature` of each of :attr:`interacting`, by its name ``"a + b"``."""
    joint_against: dict[str, float] = field(default_factory=dict)
    """For the first of :attr:`interacting` that explains the residual beyond noise: the fall in
    BIC from each of its two candidates alone, and from the best single candidate, to the pair
    (over the pair's rows); positive: the pair is worth its parameters."""
    joint_partial: dict[str, float] = field(default_factory=dict)
    """For the same pair: the partial F-test p-value of the pair against each of its two
    candidates alone (nested: the pair with one candidate at the scene's value is the other
    alone), what the second candidate and the interaction add."""
    residual_seeds: list[int] = field(default_factory=list)
    """The baseline's seeds the residual averages: those no signature runs (:func:`split_seeds`)."""

    @property
    def joint(self) -> CandidateFit | None:
        """The first pair run together that explains the residual beyond noise, adds to each of
        its candidates alone beyond noise (partial F-test p-values below ``alpha`` / the number
        of pairs) and is better than the best single candidate by more than 2 in BIC (positive
        evidence; that one need not be of the pair): two effects missing at once, found
        together; else None."""
        f = next((f for f in self.interacting if f.explains), None)
        if f is None or not self.joint_against or min(self.joint_against.values()) <= 2.0:
            return None
        if not self.joint_partial or not max(self.joint_partial.values()) < self.alpha / len(self.interacting):
            return None
        return f

    @property
    def picks(self) -> list[CandidateFit]:
        """What the loop switches on next: the two candidates of :attr:`joint` (each its own fit,
        its part of the pair's), else :attr:`pick` and :attr:`second` where there are."""
        j = self.joint
        if j is None:
            return [f for f in (self.pick, self.second) if f is not None]
        ps = self.pair_signatures[j.candidate]
        out = []
        for i, g in enumerate((ps.first, ps.second)):
            lo, hi = g.candidate.bounds()[0]
            out.append(dataclasses.replace(j, candidate=g.candidate.name, k=1, change=[j.change[i]],
                                           change_std=[j.change_std[i]], implied=[j.implied[i]],
                                           in_range=bool(lo <= j.implied[i] <= hi)))
        return out

    @property
    def best_pair(self) -> CandidateFit | None:
        """The first pair that explains the residual beyond noise, or None."""
        return self.pairs[0] if self.pairs and self.pairs[0].explains else None

    @property
    def second(self) -> CandidateFit | None:
        """The first candidate that explains what the best one leaves beyond noise, where that
        is more than noise (the best's chi-square p-value of what it leaves below ``alpha``, as
        for the pairs run together); else None: what is left within noise asks for no effect
        more, however much of it another signature can follow."""
        if not (self.with_best and self.with_best[0].explains and self.ranking[0].left_pvalue < self.alpha):
            return None
        return self.with_best[0]

    @property
    def indistinct(self) -> list[str]:
        """The candidates that explain the residual beyond noise about as well as the best (BIC
        within 2 of it): the data cannot tell them from the best."""
        b = self.best
        if b is None:
            return []
        return [f.candidate for f in self.ranking[1:] if f.explains and b.delta_bic - f.delta_bic < 2.0]

    @property
    def residual(self) -> np.ndarray:
        """The residual the candidates are fitted to: simulated (mean over
        :attr:`residual_seeds`) - measured of every row (SI); NaN where none."""
        return seed_residual(self.baseline, self.residual_seeds)

    @property
    def best(self) -> CandidateFit | None:
        """The first-ranked candidate that explains the residual beyond noise, or None."""
        return self.ranking[0] if self.ranking and self.ranking[0].explains else None

    @property
    def beyond_range(self) -> CandidateFit | None:
        """Where no candidate explains the residual beyond noise: the first by the fall in BIC
        whose p-values both pass but whose implied value lies outside its physical range -- an
        effect that acts, but not by as much as the residual asks at this point of the model
        (two effects that act on each other, or one that saturates); None otherwise."""
        if self.best is not None:  # else the ranking is by the fall in BIC alone
            return None
        return next((f for f in self.ranking if f.significant and not f.in_range), None)

    @property
    def pick(self) -> CandidateFit | None:
        """The candidate the loop switches on next: :attr:`best`, else :attr:`beyond_range`."""
        return self.best if self.best is not None else self.beyond_range

    @property
    def verdict(self) -> str:
        """One line: the best candidate and its explained fraction, or :data:`NONE_BEYOND_NOISE`."""
        j = self.joint
        if j is not None:
            a, c = j.candidate.split(" + ")
            text = (f"{a} and {c} together, acting on each other, explain {100 * j.explained_fraction:.1f} % of the "
                    f"weighted residual (at {_values(j.implied)}), more than either alone or the best single "
                    f"candidate (BIC lower by at least {min(self.joint_against.values()):.3g}): two effects are "
                    f"missing at once; what is left has a reduced chi-square of {j.reduced_chi2:.3g}")
            if j.left_pvalue < self.alpha:
                text += f", more than noise (p = {j.left_pvalue:.2g})"
            return text
        b = self.best
        if b is None:
            p = self.best_pair
            far = self.beyond_range
            if p is None and far is not None:
                return (f"{NONE_BEYOND_NOISE} within the physical ranges: {far.candidate} explains "
                        f"{100 * far.explained_fraction:.1f} % of it, but only at {_values(far.implied)}, outside "
                        f"its range (an effect acting with another, or one that saturates)")
            if p is None:
                return NONE_BEYOND_NOISE
            return (f"no single candidate explains the residual beyond noise; together, {p.candidate} explain "
                    f"{100 * p.explained_fraction:.1f} % of it, both within their ranges (what is left has a "
                    f"reduced chi-square of {p.reduced_chi2:.3g}): two effects are missing at once")
        text = (f"{b.candidate} explains {100 * b.explained_fraction:.1f} % of the weighted residual; what is left "
                f"has a reduced chi-square of {b.reduced_chi2:.3g} (1 is noise)")
        if b.left_pvalue < self.alpha:
            text += (f", more than noise (p = {b.left_pvalue:.2g}): another effect is missing too, the noise floor is "
                     f"too low, or the candidates' signatures are too noisy to tell them apart -- read the ranking "
                     f"with care")
        if self.indistinct:
            text += (f"; the data cannot tell it from {', '.join(self.indistinct)} (BIC within 2): conditions that "
                     f"move these effects differently are needed to decide")
        if self.second is not None:
            s2 = self.second
            text += (f"; with it in the model, {s2.candidate} explains {100 * s2.explained_fraction:.1f} % of what is "
                     f"left beyond noise (a second effect)")
        return text

    def describe(self) -> dict:
        """JSON-able record."""
        rows, r = self.baseline.rows, self.residual
        return {
            "verdict": self.verdict, "alpha": self.alpha,
            "rows": [{"label": rows[i].row.label, "residual": _finite(r[i]), "sigma": float(self.noise.total[i]),
                      "normalised": _finite(r[i] / float(self.noise.total[i]))} for i in self.rows],
            "noise": self.noise.describe(), "ranking": [f.describe() for f in self.ranking],
            "candidates": {k: {**CANDIDATES[k].describe(), "signature": s.describe()} if k in CANDIDATES
                           else s.describe() for k, s in self.signatures.items()},
            "skipped": self.skipped, "seeds": self.baseline.seeds, "residual_seeds": self.residual_seeds,
            "indistinct": self.indistinct, "with_best": [f.describe() for f in self.with_best],
            "pairs": [f.describe() for f in self.pairs],
            "interacting": [f.describe() for f in self.interacting],
            "pair_signatures": {k: ps.describe() for k, ps in self.pair_signatures.items()},
            "joint": None if self.joint is None else self.joint.candidate, "joint_against": self.joint_against,
            "joint_partial_f_pvalue": self.joint_partial,
            "methods": {k: s.method for k, s in self.signatures.items()},
            "morris": {k: {"parameters": (ip := s.interplay(self.noise, self.rows)),
                           "act_together_or_non_linearly": Signature.acts_together(ip)}
                       for k, s in self.signatures.items() if s.method == MORRIS},
        }

    def markdown(self, title: str = "Trace: which candidate explains the residual") -> str:
        """The ranking table and the verdict, under the heading ``title``."""
        def seeds(ss: Sequence[int | None]) -> str:
            return ", ".join("scene" if s is None else str(s) for s in ss)

        lines = [f"## {title}", "",
                 f"**{self.verdict}.** Fitted rows: {len(self.rows)}; seeds of the baseline: "
                 f"{seeds(self.baseline.seeds)}, the signatures' "
                 f"{seeds([s for s in self.baseline.seeds if s not in self.residual_seeds])}, the residual the mean "
                 f"over the others ({seeds(self.residual_seeds)}), so that its seed noise is not the signatures'; "
                 f"a candidate explains "
                 f"the residual beyond noise when the F-test and the chi-square p-values are below "
                 f"{self.alpha:g} / {max(1, len(self.ranking))} and its implied value is in range.", "",
                 "| rank | candidate | explains | explained | change (± s.e.) | implied | F p | chi2 p | ΔAIC | "
                 "ΔBIC | reduced chi2 | why not |",
                 "| ---: | --- | --- | ---: | --- | --- | ---: | ---: | ---: | ---: | ---: | --- |"]
        for f in self.ranking:
            change = ", ".join(f"{c:+.3g} ± {s:.2g}" for c, s in zip(f.change, f.change_std))
            implied = _values(f.implied)
            lines.append(f"| {f.rank} | {f.candidate} | {'yes' if f.explains else 'no'} | "
                         f"{100 * f.explained_fraction:.1f} % | {change} | {implied} | {f.f_pvalue:.3g} | "
                         f"{f.chi2_pvalue:.3g} | {f.delta_aic:+.2f} | {f.delta_bic:+.2f} | {f.reduced_chi2:.3g} | "
                         f"{f.why or ''} |")
        for k, why in self.skipped.items():
            lines.append(f"| – | {k} | skipped | – | – | – | – | – | – | – | – | {why} |")
        if self.with_best:
            lines += ["", f"With {self.ranking[0].candidate} in the model, what each other candidate adds (partial "
                      f"F-test; explained: of what {self.ranking[0].candidate} leaves; ΔBIC against it alone):", "",
                      "| rank | candidate | explains | explained | change (± s.e.) | F p | chi2 p | ΔBIC | why not |",
                      "| ---: | --- | --- | ---: | --- | ---: | ---: | ---: | --- |"]
            for f in self.with_best:
                change = ", ".join(f"{c:+.3g} ± {s:.2g}" for c, s in zip(f.change, f.change_std))
                lines.append(f"| {f.rank} | {f.candidate} | {'yes' if f.explains else 'no'} | "
                             f"{100 * f.explained_fraction:.1f} % | {change} | {f.f_pvalue:.3g} | "
                             f"{f.chi2_pvalue:.3g} | {f.delta_bic:+.2f} | {f.why or ''} |")
        if self.pairs:
            lines += ["", "No single candidate explains the residual beyond noise: every two together (the first "
                      "five pairs; both p-values below the bound over the pairs and both values in range to explain "
                      "it):", "",
                      "| rank | candidates | explains | explained | implied | F p | chi2 p | ΔBIC | reduced chi2 | "
                      "why not |",
                      "| ---: | --- | --- | ---: | --- | ---: | ---: | ---: | ---: | --- |"]
            for f in self.pairs[:5]:
                implied = _values(f.implied)
                lines.append(f"| {f.rank} | {f.candidate} | {'yes' if f.explains else 'no'} | "
                             f"{100 * f.explained_fraction:.1f} % | {implied} | {f.f_pvalue:.3g} | "
                             f"{f.chi2_pvalue:.3g} | {f.delta_bic:+.2f} | {f.reduced_chi2:.3g} | {f.why or ''} |")
        if self.interacting:
            lines += ["", "Pairs of the candidates that explain most on their own, run together at the corner of "
                      "their levels and fitted with their interaction (the first five; both p-values below the bound "
                      "over these pairs and both values in range to explain it):", "",
                      "| rank | candidates | explains | explained | implied | F p | chi2 p | ΔBIC | reduced chi2 | "
                      "why not |",
                      "| ---: | --- | --- | ---: | --- | ---: | ---: | ---: | ---: | --- |"]
            for f in self.interacting[:5]:
                lines.append(f"| {f.rank} | {f.candidate} | {'yes' if f.explains else 'no'} | "
                             f"{100 * f.explained_fraction:.1f} % | {_values(f.implied)} | {f.f_pvalue:.3g} | "
                             f"{f.chi2_pvalue:.3g} | {f.delta_bic:+.2f} | {f.reduced_chi2:.3g} | {f.why or ''} |")
            if self.joint_against:
                lines += ["", "The first of them that explains the residual against " + ", ".join(
                    f"{k} alone: ΔBIC {v:+.2f}" + (f", partial F p {self.joint_partial[k]:.3g}"
                                                   if k in self.joint_partial else "")
                    for k, v in self.joint_against.items())
                    + f" (switched on together where both partial p-values are below {self.alpha:g} / "
                      f"{len(self.interacting)} and every ΔBIC above 2: "
                      f"{'yes' if self.joint is not None else 'no'})."]
        lines += self._signature_lines()
        return "\n".join(lines) + "\n"

    def _signature_lines(self) -> list[str]:
        """Which method gave the signatures and, per candidate of several parameters, what its
        Morris elementary effects say: whether its parameters act on each other or non-linearly."""
        if not self.signatures:
            return []
        by = {m: [k for k, s in self.signatures.items() if s.method == m] for m in (ONE_AT_A_TIME, MORRIS)}
        lines = ["", "Signatures: " + "; ".join(f"{_METHOD_WORDS[m]} for {', '.join(ks)}"
                                                for m, ks in by.items() if ks) + "."]
        if not by[MORRIS]:
            return lines
        lines += ["", f"| candidate | parameter | box | trajectories | rows it moves | of them σ/μ* ≥ "
                  f"{MORRIS_CURVED:g} | median σ/μ* |", "| --- | --- | --- | ---: | ---: | ---: | ---: |"]
        readings = []
        for k in by[MORRIS]:
            s = self.signatures[k]
            ip = s.interplay(self.noise, self.rows)
            for name, v in ip.items():
                box = sorted((s.base[name], s.levels[name][0]))
                ratio = "–" if v["median_ratio"] is None else f"{v['median_ratio']:.2g}"
                lines.append(f"| {k} | {name} | {box[0]:.4g} – {box[1]:.4g} | {s.trajectories} | {v['moves']} | "
                             f"{v['curved']} | {ratio} |")
            together = Signature.acts_together(ip)
            if together:
                readings.append(f"{k}: its parameters act on each other or non-linearly (the elementary effects of "
                                f"{', '.join(together)} change across the box on at least half the rows they move; "
                                f"Morris cannot tell an interaction from a curvature): its slopes are means over the "
                                f"box, and a fit on them is a linear stand-in there")
            else:
                readings.append(f"{k}: its parameters act about linearly and each on its own within the box (σ/μ* "
                                f"below {MORRIS_CURVED:g} on most rows they move): its slopes hold across the box")
            idle = [n for n, v in ip.items() if not v["moves"]]
            if idle:
                readings[-1] += f"; {', '.join(idle)} moves no row beyond the seed noise"
        lines += ["", "Rows it moves: μ* above twice the seed noise of one elementary effect (√(2/m)·s over the "
                  "step, 2/3 of the box); σ counts where it too is above it.", "",
                  *(f"- {r}." for r in readings)]
        return lines


_METHOD_WORDS = {ONE_AT_A_TIME: "one at a time (each parameter at its levels, the others at the scene's values)",
                 MORRIS: "Morris elementary effects (SALib; the slope is mu, the mean effect over the box)"}


def _values(vals: Sequence[float]) -> str:
    return ", ".join(f"{v:.3g}" for v in vals)


def noise_pvalue(z: np.ndarray) -> float:
    """Chi-square p-value of normalised residuals ``z`` (residual / sigma, sigma taken as known;
    the finite ones, each a degree of freedom): small when more than noise is left. NaN when
    none is finite."""
    from scipy import stats

    z = np.asarray(z, dtype=float)
    z = z[np.isfinite(z)]
    return float(stats.chi2.sf(float(z @ z), z.size)) if z.size else math.nan


def seed_residual(baseline: ValidationResult, seeds: Sequence[int | None]) -> np.ndarray:
    """Per row of ``baseline``, the mean of its values at ``seeds`` (of ``baseline.seeds``) less
    the measured value (SI); NaN where a run gave none."""
    at = [list(baseline.seeds).index(s) for s in seeds]
    out = np.full(len(baseline.rows), np.nan)
    for i, rr in enumerate(baseline.rows):
        vals = [rr.per_seed[j] for j in at] if rr.per_seed else [rr.simulated]
        if vals and all(v is not None for v in vals):
            out[i] = float(np.mean(vals)) - rr.row.value
    return out


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _number(key: str, value: Any, low: float, high: float, low_open: bool = False, high_open: bool = False) -> float:
    """``value`` as a float, else :func:`~warpdem.errors.bad_value` naming ``key`` and the range."""
    inside = (isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)
              and (value > low if low_open else value >= low) and (value < high if high_open else value <= high))
    if not inside:
        raise bad_value(key, value, "a number in " + range_text(low, high, low_open, high_open))
    return float(value)




NOISE_SEEDS = (1, 2, 3, 4)
"""Default particle seeds of the repeat baseline runs beside the scene's own."""


def split_seeds(noise_seeds: Sequence[int],
                signature_seeds: Sequence[int] | None = None) -> tuple[list[int], list[int]]:
    """The noise seeds (beside the scene's own) that each signature is averaged over, and those
    the residual averages: ``signature_seeds`` and the other noise seeds; None: the first half
    of ``noise_seeds`` (rounded down) and the rest. The scene's own seed is always the
    signatures'. :class:`ConfigError` where no noise seed is left for the residual."""
    noise = [int(s) for s in noise_seeds]
    sig = noise[:len(noise) // 2] if signature_seeds is None else [int(s) for s in signature_seeds]
    rest = [s for s in noise if s not in sig]
    if not rest:
        raise ConfigError(f"noise_seeds = {noise!r}, signature_seeds = {sig!r}: no noise seed is left for the "
                          f"residual; it needs one that no signature runs (nor the scene's own seed, the "
                          f"signatures' too), so that its seed noise is not the signatures' (give more noise_seeds, "
                          f"or fewer signature_seeds)")
    return sig, rest


def check_trace_options(candidates: Any = None, noise_seeds: Any = NOISE_SEEDS, signature_seeds: Any = None,
                        min_relative_uncertainty: Any = 0.01, alpha: Any = 0.05) -> None:
    """The trace's options (:func:`trace`, :func:`~warpdem.loop.loop.close_loop`), checked
    before anything runs, else :class:`ConfigError` naming the key and what is allowed:
    ``candidates`` None (all) or a list of names of :data:`CANDIDATES` or :class:`Candidate`
    objects, each once; ``noise_seeds`` whole numbers in the scene's seed range, each once;
    ``signature_seeds`` None or some of the noise seeds, at least one noise seed left for the
    residual (:func:`split_seeds`);
    ``min_relative_uncertainty`` in [0, 1]; ``alpha`` in (0, 1)."""
    if candidates is not None:
        known = ", ".join(CANDIDATES)
        if isinstance(candidates, (str, bytes, Candidate)) or not isinstance(candidates, Sequence):
            raise ConfigError(f"candidates = {candidates!r}: must be a list of candidate names ({known}; None: all)")
        if not candidates:
            raise ConfigError(f"candidates = {list(candidates)!r}: none to trace; name one or more of {known} "
                              f"(None: all)")
        names = [c.name if isinstance(c, Candidate) else c for c in candidates]
        unknown = [c for c in candidates if not isinstance(c, Candidate) and (not isinstance(c, str)
                                                                               or c not in CANDIDATES)]
        if unknown:
            raise ConfigError(f"candidates {unknown}: unknown; known are {known}")
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ConfigError(f"candidates {twice}: given twice; each candidate once")
    noise = check_seeds("noise_seeds", noise_seeds)
    if signature_seeds is not None:
        missing = [s for s in check_seeds("signature_seeds", signature_seeds) if s not in noise]
        if missing:
            raise ConfigError(f"signature_seeds {missing}: not among the noise seeds {noise}; each signature seed "
                              f"must be one the baseline runs")
    split_seeds(noise, signature_seeds)
    _number("min_relative_uncertainty", min_relative_uncertainty, 0.0, 1.0)
    _number("alpha", alpha, 0.0, 1.0, low_open=True, high_open=True)


def baseline_with_seeds(data: MeasuredData, noise_seeds: Sequence[int], *, scene_set: str, device: str,
                        out_dir: str | os.PathLike, log: Callable[[str], None] | None = None,
                        **validate_options: Any) -> ValidationResult:
    """Every condition with the scene files' own seed and with each of ``noise_seeds``: one
    validation whose rows hold the mean over all of them and ``per_seed`` in that order (the
    scene's seed first), its ``seeds`` ``[None, *noise_seeds]``."""
    own = validate(data, scene_set=scene_set, device=device, out_dir=out_dir, seeds=None, write_report=False,
                   log=log, **validate_options)
    if not noise_seeds:
        return own
    more = validate(data, scene_set=scene_set, device=device, out_dir=out_dir, seeds=list(noise_seeds),
                    write_report=False, log=log, **validate_options)
    rows = []
    for a, b in zip(own.rows, more.rows):
        per_seed = [a.simulated, *(b.per_seed if len(noise_seeds) > 1 else [b.simulated])]
        vals = [v for v in per_seed if v is not None]
        sim = float(np.mean(vals)) if len(vals) == len(per_seed) else None
        rows.append(RowResult(row=a.row, simulated=sim, per_seed=per_seed, runs=[*a.runs, *b.runs],
                              why=a.why or b.why, clipped=a.clipped or b.clipped))
    return ValidationResult(rows=rows, runs=[*own.runs, *more.runs], scene_set=scene_set, device=device,
                            out_dir=Path(out_dir), seeds=[None, *map(int, noise_seeds)], data_files=list(data.files))


def trace(data: MeasuredData, candidates: Sequence[str | Candidate] | None = None, *, scene_set: str = "cpu",
          device: str = "cpu", out_dir: str | os.PathLike = "out/loop", noise_seeds: Sequence[int] = NOISE_SEEDS,
          min_relative_uncertainty: float = 0.01, alpha: float = 0.05, baseline: ValidationResult | None = None,
          signature_seeds: Sequence[int] | None = None, log: Callable[[str], None] | None = None,
          workers: int | None = None, scheduler: str | None = None,
          sensitivity_trajectories: int = SENSITIVITY_TRAJECTORIES, pair_candidates: int = PAIR_CANDIDATES,
          bed_scatter: bool = False, **validate_options: Any) -> Trace:
    """Baseline, noise floor, signatures and ranking (the module docstring says how) of
    ``candidates`` (names in :data:`~warpdem.loop.candidates.CANDIDATES` or :class:`Candidate`
    objects; default every registered one) on ``data``. Every run goes into ``out_dir/runs``
    (reused by a later call). ``baseline``: a validation with several seeds already made (its
    seeds in place of the scene's and ``noise_seeds``).
    ``signature_seeds``: the noise seeds besides the scene's that each signature is averaged
    over (default the first half of the baseline's; ``()``: the scene's seed only, signatures as
    noisy as one run); the residual is the mean over the baseline's other seeds
    (:func:`split_seeds`; at least one).
    ``workers``: the candidates' signatures, then the pairs run together, in that many worker
    processes of a Dask cluster of this machine, one task per candidate or pair
    (:func:`warpdem.loop.parallel.map_signatures`, :func:`~warpdem.loop.parallel.map_pairs`;
    None or 1: one after another here);
    ``scheduler``: on the Dask cluster at that address or scheduler file instead. Either way the
    signatures and the ranking are those of one after another; the baseline runs here first.
    ``sensitivity_trajectories``: the Morris trajectories of each candidate of two or more
    parameters (:func:`signature`); checked, as ``workers`` is, before anything runs.
    ``pair_candidates``: where what the first-ranked candidate leaves of the residual is more than
    noise (its chi-square p-value below ``alpha``), the number of one-parameter candidates, those
    that explain most of the residual on their own, whose every pair is run together at the corner
    of their levels (:func:`interacting_pair`; one setting per pair, one task per pair on the
    Dask cluster of ``workers`` or ``scheduler``) and fitted with its
    interaction (:attr:`Trace.interacting`, :attr:`Trace.joint`); 0: none.
    ``bed_scatter``: the noise floor counts the scatter of the one bed a row measured once was
    measured on (:func:`noise_floor`)."""
    from .parallel import check_workers, map_pairs, map_signatures

    check_trace_options(candidates, noise_seeds, signature_seeds, min_relative_uncertainty, alpha)
    check_sensitivity_trajectories(sensitivity_trajectories)
    check_pair_candidates(pair_candidates)
    check_bed_scatter(bed_scatter)
    parallel = check_workers(workers, scheduler)
    cands = [c if isinstance(c, Candidate) else CANDIDATES[c]
             for c in (candidates if candidates is not None else list(CANDIDATES))]
    several = [c.name for c in cands if len(c.names) > 1]
    if several and importlib.util.find_spec("SALib") is None:
        raise ConfigError(f"candidates {several}: of two or more parameters, their signatures need SALib's Morris "
                          f"method (pip install 'warpdem[loop]')")
    if baseline is None:
        baseline = baseline_with_seeds(data, noise_seeds, scene_set=scene_set, device=device, out_dir=out_dir,
                                       log=log, **validate_options)
    sig_seeds, apart = split_seeds([s for s in baseline.seeds if s is not None], signature_seeds)
    noise = noise_floor(baseline, min_relative_uncertainty, averaged=len(apart), bed_scatter=bed_scatter)
    noise.signature_seeds = 1 + len(sig_seeds)
    rows = fitted_rows(data.rows)
    residual = seed_residual(baseline, apart)
    sigs: dict[str, Signature] = {}
    fits: list[CandidateFit] = []
    skipped: dict[str, str] = {}
    got: list[Signature | str] | None = None
    if parallel:  # one task per candidate; what each gives, in this order
        got = map_signatures(data, [c for c in cands if c is not None], baseline, scene_set=scene_set, device=device,
                             out_dir=out_dir, seeds=sig_seeds, workers=workers, scheduler=scheduler, log=log,
                             sensitivity_trajectories=sensitivity_trajectories, **validate_options)
    for k, c in enumerate(cands):
        assert c is not None
        if got is not None:
            given = got[k]
        else:
            given = signature_or_skip(data, c, baseline, scene_set=scene_set, device=device, out_dir=out_dir,
                                      seeds=sig_seeds, log=log, sensitivity_trajectories=sensitivity_trajectories,
                                      **validate_options)
        if isinstance(given, str):
            skipped[c.name] = given
            continue
        sig = given
        sigs[c.name] = sig
        fits.append(fit_signature(sig, residual, noise.fit, rows))
    ranking = rank(fits, alpha)
    with_best: list[CandidateFit] = []
    if ranking and ranking[0].explains:
        b = ranking[0]
        with_best = rank([fit_added(sigs[b.candidate], sigs[f.candidate], residual, noise.fit, rows)
                          for f in ranking[1:]], alpha)
    pairs: list[CandidateFit] = []
    if ranking and not ranking[0].explains:
        names = [f.candidate for f in ranking]
        pairs = rank([fit_pair(sigs[x], sigs[y], residual, noise.fit, rows)
                      for i, x in enumerate(names) for y in names[i + 1:]], alpha)
    # where what the best single candidate leaves is more than noise, the candidates that explain
    # most on their own, two at a time, run together
    enough = not ranking or not ranking[0].left_pvalue < alpha
    alone = [] if enough else [
        f.candidate for f in sorted(fits, key=lambda f: -f.explained_fraction)
        if math.isfinite(f.f_pvalue) and sigs[f.candidate].method == ONE_AT_A_TIME
        and len(sigs[f.candidate].candidate.names) == 1][:pair_candidates]
    to_run = [(sigs[x], sigs[y]) for i, x in enumerate(alone) for y in alone[i + 1:]]
    run_options = dict(scene_set=scene_set, device=device, out_dir=out_dir, seeds=sig_seeds, log=log,
                       **validate_options)
    if parallel and to_run:  # one task per pair
        got_pairs = map_pairs(data, to_run, baseline, workers=workers, scheduler=scheduler, **run_options)
    else:
        got_pairs = [interacting_pair(data, a, b, baseline, **run_options) for a, b in to_run]
    pair_sigs = {ps.candidate.name: ps for ps in got_pairs}
    interacting = rank([_fit_along([ps], residual, noise.fit, rows) for ps in pair_sigs.values()], alpha)
    against: dict[str, float] = {}
    partial: dict[str, float] = {}
    first = next((f for f in interacting if f.explains), None)
    if first is not None:
        ps = pair_sigs[first.candidate]
        use = _fit_rows([ps], residual, noise.fit, rows)
        best_single = ranking[0].candidate if ranking else None
        members = (ps.first.candidate.name, ps.second.candidate.name)
        for name in dict.fromkeys([*members, best_single]):
            if name is None:
                continue
            alone_fit = _fit_along([sigs[name]], residual, noise.fit, use)
            against[name] = alone_fit.bic - first.bic
            if name in members:
                partial[name] = _partial_f(alone_fit.ssr, first.ssr, len(use), 1, first.k)
    return Trace(baseline, noise, rows, sigs, ranking, skipped, alpha, with_best, pairs, interacting, pair_sigs,
                 against, partial, residual_seeds=apart)
