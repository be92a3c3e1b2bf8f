"""The default scene's tool pass: draught is zero before the hoe touches the soil, rises during
entry and levels off during travel. Run at a reduced bin width (0.09 m instead of 0.12 m, about
7 500 particles) to keep this file near half a minute on one CPU core; the full default scene is
what ``warpdem demo`` runs."""
import numpy as np
import pytest

from warpdem.scenes import DEFAULT_SCENE, load_scene


@pytest.fixture(scope="module")
def demo_pass(tmp_path_factory):
    exp = load_scene(DEFAULT_SCENE, ["bin.width_m=0.09"])
    model, state, solver = exp.prepare("cpu", cache_dir=tmp_path_factory.mktemp("beds"))
    before = state.particle_q.numpy().copy()
    rec = exp.run_pass(model, state, solver)
    return exp, model, state, rec, before


def test_draught_rises_from_zero_to_steady(demo_pass):
    exp, model, _, rec, before = demo_pass
    o = exp.spec.opener
    t, draught = rec.time, rec.draught[:, 0]
    assert rec.force.shape == (len(t), 1, 3) and t[-1] == pytest.approx(exp.duration, abs=2e-3)
    # before contact: the tip starts 5 mm above the nominal surface; particle tops reach at most
    # one radius above it
    top = float(np.max(before[:, 2] + model.particle_radius.numpy()))
    t_touch = (exp.surface_z + o.start_clearance_m - top) / o.entry_speed_m_per_s
    assert t_touch > 0.002
    assert np.all(draught[t < t_touch] == 0.0)
    # a steady value during travel: last third of the pass within +-50 % of the middle third
    third = exp.duration / 3.0
    middle = draught[(t > third) & (t <= 2 * third)].mean()
    last = draught[t > 2 * third].mean()
    assert middle > 0.5 and last > 0.5  # N, clearly above zero (about 2-3 N)
    assert abs(last - middle) <= 0.5 * middle
    # rising: the first part of entry pulls less than the steady travel
    early = draught[(t > t_touch) & (t <= t_touch + 0.25 * exp.entry_time)].mean()
    assert early < 0.6 * last
    # the steady window the analysis uses lies in the travel phase
    w0, w1 = exp.analysis_parameters()["force_window"]
    assert exp.entry_time < w0 < w1 == pytest.approx(exp.duration)
    steady = draught[(t >= w0) & (t <= w1)]
    assert steady.mean() == pytest.approx(last, rel=0.5)


def test_pass_moves_soil_and_records_layers(demo_pass):
    exp, model, state, rec, before = demo_pass
    after = state.particle_q.numpy()
    moved = np.linalg.norm(after - before, axis=1) > 0.5 * exp.d_max
    assert moved.sum() > 50  # the opener displaced soil
    assert np.isfinite(after).all()
    d = exp.describe()
    assert [layer["tag"] for layer in d["bed"]["layers"]] == [1, 2]
    for layer in d["bed"]["layers"]:
        assert 1000.0 < layer["bulk_density_kg_per_m3"] < 2550.0 * 0.64
        assert layer["porosity"] == pytest.approx(1.0 - layer["solids_fraction"])
