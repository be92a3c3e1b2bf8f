"""The calibrated value's uncertainty covers the truth where the response bends: a stand-in
simulation whose forces saturate in the soil-tool friction (a quadratic surface misses part of
that), single runs that scatter between seeds, over independent realisations of the measurement's
noise and of the runs' seed noise. The Gauss-Newton part alone (the rows' sigma) is too narrow
there; with the design's own scatter added (a residual bootstrap of the design,
:data:`warpdem.loop.calibrate.DESIGN_BOOTSTRAP`) the truth lies within two standard deviations
about as often as a normal law says."""
import importlib
import math

import numpy as np
import pytest
from depth_stand_in import stand_in, write_data
from scipy import stats

from warpdem.loop.candidates import CANDIDATES
from warpdem.validation import load_measured

trace_module = importlib.import_module("warpdem.loop.trace")
calibrate_module = importlib.import_module("warpdem.loop.calibrate")

SEED_NOISE = 0.05
"""One run's seed-to-seed standard deviation of each metric (N)."""
MEASUREMENT = 0.02
"""The measurement's stated standard deviation (N)."""
FRICTION = "interactions.2.static_friction"
HIDDEN = {FRICTION: "0.75"}
"""The hidden soil-tool friction (the scene's is 0.3)."""
REALISATIONS = 40


def _truth(values) -> dict[str, float]:
    """Draught and vertical force (N) that saturate in the tool friction."""
    depth, bend = float(values["opener.depth_m"]), 0.6 * math.tanh(float(values.get(FRICTION, 0.3)) / 0.4)
    return {"draught_mean_N": 100 * depth * (1.0 + 1.5 * bend),
            "vertical_force_mean_N": 100 * depth * (0.4 - 0.8 * bend)}


@pytest.fixture(scope="module")
def calibrations(tmp_path_factory):
    """One calibration of the soil-tool friction per realisation, weighed as the loop weighs it
    (the baseline's noise floor, each row's single-run seed scatter)."""
    root = tmp_path_factory.mktemp("coverage")
    mp = pytest.MonkeyPatch()
    out = []
    try:
        for salt in range(REALISATIONS):
            for mod in (trace_module, calibrate_module):
                mp.setattr(mod, "validate", stand_in(_truth, SEED_NOISE, salt))
            data = load_measured(write_data(root / f"d{salt}", _truth, MEASUREMENT, salt, HIDDEN))
            base = trace_module.baseline_with_seeds(data, [1, 2, 3, 4], scene_set="paper", device="cpu",
                                                    out_dir=root / "out", log=lambda m: None)
            out.append(calibrate_module.calibrate(
                data, CANDIDATES["soil_tool_friction"], base, trace_module.noise_floor(base), scene_set="paper",
                out_dir=root / "out", log=lambda m: None, seed_spread=np.full(len(data.rows), SEED_NOISE), seed=salt))
    finally:
        mp.undo()
    return out


def test_the_uncertainty_is_its_two_parts_in_quadrature(calibrations):
    for cal in calibrations:
        m, d = cal.std_parts["measurement"]["static_friction"], cal.std_parts["design"]["static_friction"]
        assert d is not None and d > 0
        assert cal.std["static_friction"] == pytest.approx(math.hypot(m, d), rel=1e-12)
    md = calibrations[0].markdown()
    assert "from the rows' σ and" in md and "from the design's own scatter" in md


def test_the_truth_lies_within_two_standard_deviations_as_often_as_a_normal_law_says(calibrations):
    """Within 2 sigma: 95.4 % for a normal law; at least the count a binomial of that rate
    reaches with probability 0.99 (here 35 of 40). The measurement's part alone reaches far
    fewer: the surfaces' misfit of the bending response moves the optimum by more than the rows'
    sigma says."""
    off = np.array([abs(c.values["static_friction"] - float(HIDDEN[FRICTION])) for c in calibrations])
    z = off / np.array([c.std["static_friction"] for c in calibrations])
    z_measurement = off / np.array([c.std_parts["measurement"]["static_friction"] for c in calibrations])
    least = stats.binom.ppf(0.01, REALISATIONS, 2 * stats.norm.cdf(2) - 1)
    assert np.sum(z < 2) >= least, np.round(z, 2)
    assert np.sum(z_measurement < 2) < least, np.round(z_measurement, 2)
