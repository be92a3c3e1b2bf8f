"""The ranking on synthetic residual and signature vectors with a known answer: a residual made
of one signature x 0.7 plus noise ranks that candidate first with an explained fraction near 1;
pure noise explains nothing beyond noise; two signatures at once rank both above the rest; the
numpy fit gives what statsmodels gives."""
import dataclasses
import importlib

import numpy as np
import pytest

from warpdem.loop import NONE_BEYOND_NOISE, fit_candidate, rank

trace_module = importlib.import_module("warpdem.loop.trace")  # the package's `trace` is the function

N = 24


def _signatures(rng):
    return {f"c{i}": rng.normal(size=N) for i in range(5)}


def _ranked(residual, sigs, sigma):
    fits = [fit_candidate(k, residual, sigma, s[:, None], [0.0], [(-10.0, 10.0)]) for k, s in sigs.items()]
    return rank(fits)


def test_one_signature_times_0_7_plus_noise_ranks_it_first_with_explained_fraction_near_1():
    rng = np.random.default_rng(1)
    sigs = _signatures(rng)
    sigma = np.full(N, 0.05)
    residual = -(0.7 * sigs["c2"]) + rng.normal(scale=0.05, size=N)  # the model must move by +0.7 c2
    ranked = _ranked(residual, sigs, sigma)
    best = ranked[0]
    assert best.candidate == "c2" and best.explains and best.rank == 1
    assert best.explained_fraction > 0.98
    assert best.change[0] == pytest.approx(0.7, abs=0.05)
    assert best.implied[0] == pytest.approx(0.7, abs=0.05)
    assert best.f_pvalue < 1e-10 and best.chi2_pvalue < 1e-10 and best.delta_bic > 10
    assert best.reduced_chi2 == pytest.approx(1.0, abs=0.7)


def test_pure_noise_gives_no_candidate_beyond_noise():
    rng = np.random.default_rng(2)
    sigs = _signatures(rng)
    sigma = np.full(N, 0.1)
    residual = rng.normal(scale=0.1, size=N)
    ranked = _ranked(residual, sigs, sigma)
    assert not any(f.explains for f in ranked)
    assert all(f.why for f in ranked)
    t = trace_module.Trace(baseline=None, noise=None, rows=[], signatures={}, ranking=ranked)  # type: ignore[arg-type]
    assert t.best is None and t.verdict == NONE_BEYOND_NOISE


def test_two_signatures_at_once_rank_both_above_the_rest():
    rng = np.random.default_rng(3)
    sigs = _signatures(rng)
    sigma = np.full(N, 0.05)
    residual = -(0.7 * sigs["c1"] + 0.5 * sigs["c4"]) + rng.normal(scale=0.05, size=N)
    ranked = _ranked(residual, sigs, sigma)
    assert {ranked[0].candidate, ranked[1].candidate} == {"c1", "c4"}
    assert ranked[0].explains and ranked[1].explains
    assert not any(f.explains for f in ranked[2:])


def test_an_implied_value_outside_the_physical_range_does_not_explain():
    rng = np.random.default_rng(4)
    s = rng.normal(size=N)
    fit = fit_candidate("c", -0.7 * s, np.full(N, 0.01), s[:, None], [0.5], [(0.0, 1.0)])
    assert fit.implied[0] == pytest.approx(1.2) and not fit.in_range
    assert not rank([fit])[0].explains and "outside the physical range" in fit.why


def test_rows_without_a_signature_or_a_residual_are_dropped():
    s = np.array([1.0, 2.0, np.nan, 4.0, 1.0])
    r = -0.5 * np.nan_to_num(s)
    r[4] = np.nan
    fit = fit_candidate("c", r, np.full(5, 0.01), s[:, None])
    assert fit.n == 3 and fit.change[0] == pytest.approx(0.5)


def test_the_numpy_fit_equals_the_statsmodels_fit(monkeypatch):
    pytest.importorskip("statsmodels")
    import builtins
    import sys

    rng = np.random.default_rng(5)
    X = rng.normal(size=(N, 2))
    w = rng.uniform(0.5, 2.0, size=N)
    y = X @ np.array([0.3, -0.2]) + rng.normal(scale=0.3, size=N)
    sm = trace_module._wls(y, X, w)
    real_import = builtins.__import__

    def no_statsmodels(name, *args, **kw):
        if name.startswith("statsmodels"):
            raise ImportError(name)
        return real_import(name, *args, **kw)

    monkeypatch.setattr(builtins, "__import__", no_statsmodels)
    for mod in [m for m in sys.modules if m.startswith("statsmodels")]:
        monkeypatch.delitem(sys.modules, mod)
    npy = trace_module._wls(y, X, w)
    assert sm["backend"] == "statsmodels" and npy["backend"] == "numpy"
    for key in ("ssr", "f_pvalue", "llf", "aic", "bic", "llf0"):
        assert npy[key] == pytest.approx(sm[key], rel=1e-9), key
    np.testing.assert_allclose(npy["params"], sm["params"], rtol=1e-9)
    np.testing.assert_allclose(npy["bse"], sm["bse"], rtol=1e-9)


def _signature(name, slopes_by_level, base=0.1, levels=(0.25, 0.5)):
    """A Signature of one parameter with the given simulated changes at each level (rows x levels)."""
    from warpdem.loop import Candidate
    from warpdem.params import Parameter

    cand = Candidate(name=name, represents="test", parameters={"p": Parameter("1", low=0.0, high=1.0, default=base)},
                     levels={"p": levels}, overrides=lambda table, v: [])
    d = np.asarray(slopes_by_level, dtype=float)
    xs = np.array(levels) - base
    slopes = (d @ xs / (xs @ xs))[:, None]
    return trace_module.Signature(cand, {"p": base}, {"p": list(levels)}, slopes,
                                  deltas={"p": [list(map(float, d[:, j])) for j in range(len(levels))]},
                                  origins=[{"p": base}] * d.shape[0])


def test_a_curved_response_is_fitted_where_it_acts_not_at_its_first_slope():
    rng = np.random.default_rng(6)
    a, b = rng.uniform(0.5, 1.5, N), rng.uniform(2.0, 4.0, N)

    def delta(theta):  # grows faster than linearly: quadratic in the parameter change
        x = theta - 0.1
        return a * x + b * x * x

    sig = _signature("curved", np.stack([delta(0.25), delta(0.5)], axis=1))
    for theta in (0.15, 0.2, 0.4, 0.45):  # within the levels the quadratic is exact
        np.testing.assert_allclose([sig.response(i, "p", theta) for i in range(N)], delta(theta), rtol=1e-9)
    residual = -delta(0.4)  # the model must move as the effect at 0.4 does
    sigma = np.full(N, 0.01)
    linear = fit_candidate("curved", residual, sigma, sig.slopes, [0.1], [(0.0, 1.0)])
    curved = trace_module.fit_signature(sig, residual, sigma, list(range(N)))
    assert abs(linear.implied[0] - 0.4) > 0.02  # the slope through the levels misplaces it
    assert curved.implied[0] == pytest.approx(0.4, abs=1e-3) and curved.explained_fraction > 0.999


def test_beyond_the_levels_the_response_continues_along_its_tangent():
    sig = _signature("c", np.array([[1.0, 3.0]]))  # through (0.1, 0), (0.25, 1), (0.5, 3)
    q = np.polyfit([0.0, 0.15, 0.4], [0.0, 1.0, 3.0], 2)  # in the change from 0.1
    tangent = np.polyder(q)
    assert sig.response(0, "p", 0.9) == pytest.approx(3.0 + np.polyval(tangent, 0.4) * 0.4, rel=1e-12)
    assert sig.response(0, "p", 0.0) == pytest.approx(np.polyval(tangent, 0.0) * -0.1, rel=1e-12)
    # value and slope continuous at the outer level
    h = 1e-7
    assert (sig.response(0, "p", 0.5 + h) - sig.response(0, "p", 0.5 - h)) / (2 * h) == pytest.approx(
        np.polyval(tangent, 0.4), rel=1e-5)
    one = _signature("one", np.array([[1.0]]), levels=(0.25,))  # one level: the line through it
    assert one.response(0, "p", 0.9) == pytest.approx(0.8 / 0.15, rel=1e-12)


def test_what_a_second_candidate_adds_beside_the_best_is_found_and_noise_adds_nothing():
    """The second effect is found beside the best, and it is the trace's second pick while what
    the best leaves is more than noise (its chi-square p-value below alpha); judged at a level
    that p-value does not pass, no second effect is switched on, as no pair would be run."""
    rng = np.random.default_rng(7)
    cols = {f"c{i}": rng.normal(size=N) for i in range(5)}
    sigs = {k: _signature(k, np.stack([0.15 * s, 0.4 * s], axis=1)) for k, s in cols.items()}  # linear, slope s
    sigma = np.full(N, 0.05)
    residual = -(0.5 * cols["c1"] + 0.3 * cols["c3"]) + rng.normal(scale=0.05, size=N)
    rows = list(range(N))
    fits = rank([trace_module.fit_signature(s, residual, sigma, rows) for s in sigs.values()])
    best = fits[0]
    assert best.candidate == "c1" and best.explains
    added = rank([trace_module.fit_added(sigs["c1"], sigs[f.candidate], residual, sigma, rows) for f in fits[1:]])
    assert added[0].candidate == "c3" and added[0].explains
    assert added[0].change[0] == pytest.approx(0.3, abs=0.05)
    assert not any(f.explains for f in added[1:])
    t = trace_module.Trace(baseline=None, noise=None, rows=rows, signatures=sigs, ranking=fits,  # type: ignore[arg-type]
                           with_best=added)
    assert best.left_pvalue < t.alpha and t.second is added[0] and [f.candidate for f in t.picks] == ["c1", "c3"]
    quiet = dataclasses.replace(t, alpha=best.left_pvalue)  # the best's remainder judged within noise
    assert quiet.second is None and [f.candidate for f in quiet.picks] == ["c1"]
    assert "a second effect" not in quiet.verdict and "a second effect" in t.verdict
    only_one = -(0.5 * cols["c1"]) + rng.normal(scale=0.05, size=N)
    fits = rank([trace_module.fit_signature(s, only_one, sigma, rows) for s in sigs.values()])
    added = rank([trace_module.fit_added(sigs["c1"], sigs[f.candidate], only_one, sigma, rows) for f in fits[1:]])
    assert fits[0].candidate == "c1" and not any(f.explains for f in added)


def test_what_a_candidate_adds_is_measured_against_the_first_over_the_same_rows():
    """Where the other candidate has no signature on some rows, the reference is the first fitted
    alone over the rows both have: the fits are nested, so the fall in the weighted residual is
    never negative and the explained fraction lies in [0, 1]."""
    rng = np.random.default_rng(9)
    cols = {f"c{i}": rng.normal(size=N) for i in range(4)}
    sigs = {k: _signature(k, np.stack([0.15 * s, 0.4 * s], axis=1)) for k, s in cols.items()}
    sigma = np.full(N, 0.05)
    residual = -(0.5 * cols["c1"] + 0.3 * cols["c2"]) + rng.normal(scale=0.05, size=N)
    rows = list(range(N))
    for k in ("c0", "c2", "c3"):
        sigs[k].slopes[:5] = np.nan  # no signature on the first five rows
        added = trace_module.fit_added(sigs["c1"], sigs[k], residual, sigma, rows)
        alone = trace_module.fit_signature(sigs["c1"], residual, sigma, rows[5:])
        assert added.n == N - 5
        assert added.ssr0 == pytest.approx(alone.ssr, rel=1e-9) and added.ssr <= added.ssr0
        assert 0.0 <= added.explained_fraction <= 1.0
    found = trace_module.fit_added(sigs["c1"], sigs["c2"], residual, sigma, rows)
    assert found.change[0] == pytest.approx(0.3, abs=0.05)


def test_a_response_that_turns_is_fitted_at_its_best_setting_and_its_numbers_are_of_that_setting():
    """A response that rises and falls back within the range (a row moved one way at the first
    level and less at the second, as a grain shape's voidage may be): the fit takes the setting
    of least weighted residual over the whole range -- checked on a fine grid of the response curve
    itself -- and its SSR is the SSR at the value it reports, not that of a linear stand-in."""
    rng = np.random.default_rng(12)
    a = rng.uniform(0.5, 1.5, N)
    curve = np.stack([a, a * rng.uniform(0.0, 0.8, N)], axis=1)  # up at the first level, back down at the second
    sig = _signature("turns", curve)
    # where it falls back: the rising side matches no row's value at every row at once
    residual = -sig.change_at([0.42 - 0.1]) + rng.normal(scale=0.01, size=N)
    sigma = np.full(N, 0.01)
    fit = trace_module.fit_signature(sig, residual, sigma, list(range(N)))
    grid = np.linspace(0.0, 1.0, 4001)
    ssr = [np.sum((-residual - sig.change_at([g - 0.1])) ** 2 / sigma**2) for g in grid]
    assert fit.implied[0] == pytest.approx(grid[int(np.argmin(ssr))], abs=1e-3)
    assert fit.implied[0] == pytest.approx(0.42, abs=0.01)
    at = sig.change_at([fit.implied[0] - 0.1])
    assert fit.ssr == pytest.approx(np.sum((-residual - at) ** 2 / sigma**2), rel=1e-6)
    assert fit.in_range and fit.explained_fraction > 0.99


def test_two_candidates_fitted_together_recover_both_changes():
    rng = np.random.default_rng(8)
    s1, s2 = rng.normal(size=N), rng.normal(size=N)
    a = _signature("a", np.stack([0.15 * s1, 0.4 * s1], axis=1))
    b = _signature("b", np.stack([0.15 * s2, 0.4 * s2], axis=1))
    residual = -(0.5 * s1 + 0.3 * s2) + rng.normal(scale=0.02, size=N)
    fit = trace_module.fit_pair(a, b, residual, np.full(N, 0.02), list(range(N)))
    assert fit.candidate == "a + b" and fit.k == 2 and fit.explained_fraction > 0.99
    np.testing.assert_allclose(fit.change, [0.5, 0.3], atol=0.02)
    assert fit.in_range and rank([fit])[0].explains
