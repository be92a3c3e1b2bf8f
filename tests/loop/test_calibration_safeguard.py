"""The calibration rests on runs, not on a surface: a stand-in whose forces jump where the tool
friction passes 0.8 (a bed that jams against the tool), so that a quadratic over the whole range
follows the design points beyond it and its optimum misses. The runs at that optimum fit the
training rows worse than the single run of a design point does; the surfaces of the points about
that design point are fitted, their optimum is run, and those runs, which fit better, are kept:
the friction is recovered and the held-out error falls."""
import importlib
import re
from pathlib import Path

import numpy as np
import pytest
from depth_stand_in import stand_in, write_data

from warpdem.loop.candidates import CANDIDATES
from warpdem.validation import load_measured

trace_module = importlib.import_module("warpdem.loop.trace")
calibrate_module = importlib.import_module("warpdem.loop.calibrate")

FRICTION = "interactions.2.static_friction"
TRUE = 0.5
JAM = 0.8
"""The tool friction beyond which the stand-in's forces jump."""
NOISE = 0.02
"""One run's seed-to-seed standard deviation and the measurement's (N)."""


def _truth(values) -> dict[str, float]:
    depth, mu = float(values["opener.depth_m"]), float(values.get(FRICTION, 0.3))
    jam = 200 * max(0.0, mu - JAM) ** 2
    return {"draught_mean_N": 100 * depth * (1.0 + 1.5 * mu + jam),
            "vertical_force_mean_N": 100 * depth * (0.4 - 0.8 * mu - jam)}


@pytest.mark.parametrize("salt", range(3))
def test_a_surface_that_misleads_is_replaced_by_the_surfaces_about_the_best_run(tmp_path, monkeypatch, salt):
    for mod in (trace_module, calibrate_module):
        monkeypatch.setattr(mod, "validate", stand_in(_truth, NOISE, salt))
    data = load_measured(write_data(Path(tmp_path / "d"), _truth, NOISE, salt, {FRICTION: repr(TRUE)}))
    base = trace_module.baseline_with_seeds(data, [1, 2, 3, 4], scene_set="paper", device="cpu",
                                            out_dir=tmp_path / "out", log=lambda m: None)
    cal = calibrate_module.calibrate(data, CANDIDATES["soil_tool_friction"], base, trace_module.noise_floor(base),
                                     scene_set="paper", out_dir=tmp_path / "out", log=lambda m: None,
                                     seed_spread=np.full(len(data.rows), NOISE), seed=salt)
    assert any(p["static_friction"] > JAM for p in cal.design)  # the design reaches the jam
    said = next(n for n in cal.notes if n.startswith("the runs at the surfaces' optimum"))
    surfaces = float(re.search(r"optimum, static_friction = ([0-9.]+)", said).group(1))
    assert abs(surfaces - TRUE) > 0.05, said
    assert said.endswith("and are kept"), said
    value, std = cal.values["static_friction"], cal.std["static_friction"]
    assert value == pytest.approx(TRUE, abs=0.03) and abs(value - TRUE) < 3 * std, (value, std)
    assert cal.held_out_ratio < 0.5
