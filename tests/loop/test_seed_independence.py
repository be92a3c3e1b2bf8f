"""The residual's seed noise is not the signatures': the baseline's seeds split between the
signatures and the residual, and what that does to a candidate that does nothing.

A signature is a change from the baseline runs of its seeds; a residual averaged over the same
runs carries the same seed noise with the same sign, so that a candidate that moves nothing
fits part of it. Measured here with a stand-in simulation (each row a smooth function of the
depth plus seed noise, the signature runs' noise drawn apart from the baseline's, as a run that
settles its own bed draws it) over many independent realisations: with the residual from seeds
no signature runs, a candidate that does nothing explains the residual beyond noise at about the
test's nominal rate and explains on average what one column fits of pure noise, 1/n of it; with
the residual from the signatures' own seeds, far more often."""
import importlib

import numpy as np
import pytest
from depth_stand_in import stand_in, write_data
from scipy import stats

from warpdem.errors import ConfigError
from warpdem.loop import Candidate
from warpdem.params import DIMENSIONLESS, Parameter
from warpdem.validation import load_measured

trace_module = importlib.import_module("warpdem.loop.trace")

SEED_NOISE = 0.05
"""One run's seed-to-seed standard deviation of each metric (N)."""
MEASUREMENT = 0.02
"""The measurement's stated standard deviation (N)."""
REALISATIONS = 60
ALPHA = 0.05

NOTHING = Candidate(name="does_nothing", represents="a soil-wall friction the stand-in does not depend on",
                    parameters={"static_friction": Parameter(DIMENSIONLESS, low=0.0, high=1.5, default=0.5)},
                    overrides=lambda table, v: [f"interactions.1.static_friction={v['static_friction']!r}"],
                    levels={"static_friction": (1.0,)},
                    baseline=lambda table: {"static_friction": float(table["interactions"][1]["static_friction"])})


def _truth(values) -> dict[str, float]:
    """Draught and vertical force (N) of the working depth alone."""
    depth = float(values["opener.depth_m"])
    return {"draught_mean_N": 100 * depth * (1.0 + 30 * depth), "vertical_force_mean_N": 100 * depth * 0.4}


def _binomial_upper(n: int, p: float, level: float = 1e-3) -> int:
    """The count of n draws at rate p that is exceeded with probability below ``level``."""
    return int(stats.binom.isf(level, n, p))


@pytest.fixture(scope="module")
def realisations(tmp_path_factory):
    """Per realisation: the trace's fit of the candidate that does nothing (residual from seeds
    apart) and the same signature fitted to the residual of its own seeds."""
    mp = pytest.MonkeyPatch()
    out = []
    try:
        for salt in range(REALISATIONS):
            mp.setattr(trace_module, "validate", stand_in(_truth, SEED_NOISE, salt))
            folder = tmp_path_factory.mktemp(f"r{salt}")
            data = load_measured(write_data(folder, _truth, MEASUREMENT, salt))
            tr = trace_module.trace(data, [NOTHING], scene_set="paper", out_dir=folder / "out", log=lambda m: None,
                                    pair_candidates=0)
            sig = tr.signatures[NOTHING.name]
            shared_seeds = [s for s in tr.baseline.seeds if s not in tr.residual_seeds]
            shared = trace_module.seed_residual(tr.baseline, shared_seeds)
            noise = trace_module.noise_floor(tr.baseline, averaged=len(shared_seeds))
            noise.signature_seeds = tr.noise.signature_seeds
            [same] = trace_module.rank([trace_module.fit_signature(sig, shared, noise.fit, tr.rows)], ALPHA)
            out.append((tr, tr.ranking[0], same))
    finally:
        mp.undo()
    return out


def test_the_residual_averages_the_noise_seeds_no_signature_runs(realisations):
    tr, _, _ = realisations[0]
    assert tr.baseline.seeds == [None, 1, 2, 3, 4] and tr.residual_seeds == [3, 4]
    assert tr.noise.seeds == 2 and tr.noise.signature_seeds == 3  # the scene's, 1 and 2
    by_hand = np.array([np.mean(rr.per_seed[3:]) - rr.row.value for rr in tr.baseline.rows])
    assert np.allclose(tr.residual, by_hand, rtol=0, atol=1e-12)
    assert tr.describe()["residual_seeds"] == [3, 4]
    assert "the residual the mean over the others (3, 4)" in tr.markdown()


def test_a_candidate_that_does_nothing_explains_noise_at_the_nominal_rate(realisations):
    n = len(realisations[0][0].rows)
    apart = np.array([f.explained_fraction for _, f, _ in realisations])
    found = sum(f.explains for _, f, _ in realisations)
    # one column fitted to n independent normal rows explains Beta(1/2, (n - 1)/2) of them: mean 1/n
    assert abs(apart.mean() - 1 / n) < 3 * np.sqrt(stats.beta(0.5, (n - 1) / 2).var() / len(apart))
    assert found <= _binomial_upper(len(realisations), ALPHA)


def test_the_residual_of_the_signatures_own_seeds_makes_it_explain_far_more(realisations):
    apart = np.array([f.explained_fraction for _, f, _ in realisations])
    same = np.array([f.explained_fraction for _, _, f in realisations])
    assert same.mean() > 3 * apart.mean()
    assert sum(f.explains for _, _, f in realisations) > _binomial_upper(len(realisations), ALPHA)


def test_the_split_of_the_noise_seeds():
    assert trace_module.split_seeds([1, 2, 3, 4]) == ([1, 2], [3, 4])
    assert trace_module.split_seeds([5, 6, 7]) == ([5], [6, 7])
    assert trace_module.split_seeds([9]) == ([], [9])
    assert trace_module.split_seeds([1, 2, 3], [3]) == ([3], [1, 2])
    for noise, sig in (([], None), ([1, 2], [1, 2])):
        with pytest.raises(ConfigError, match="no noise seed is left for the residual"):
            trace_module.split_seeds(noise, sig)
