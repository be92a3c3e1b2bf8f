"""The signature of a candidate of two or more parameters from SALib's Morris method
(warpdem/loop/trace.py), on tests/loop/test_loop.py's stand-in simulation (each condition's
metrics a known function of the scene keys, plus seed noise): mu equals the analytic slope in
SI per parameter unit, sigma the spread of the analytic elementary effects where the two
parameters act on each other, and the report says so; a hidden two-parameter effect is ranked
first and both values recovered; a one-parameter candidate keeps the one-at-a-time signature bit
for bit; a bad number of trajectories is refused before anything runs."""
import importlib
import importlib.util
from pathlib import Path

import numpy as np
import pytest
import test_loop as stand_in
from test_loop import BASE

from warpdem.cli import main
from warpdem.errors import ConfigError
from warpdem.loop import CANDIDATES, Candidate, interaction_index, register_candidate
from warpdem.params import DIMENSIONLESS, Parameter
from warpdem.validation import load_measured

trace_module = importlib.import_module("warpdem.loop.trace")
loop_module = importlib.import_module("warpdem.loop.loop")
calibrate_module = importlib.import_module("warpdem.loop.calibrate")
parallel_module = importlib.import_module("warpdem.loop.parallel")

NAME = "tool_friction_and_cohesion"
HIDDEN = ["interactions.2.static_friction=0.6", 'interactions.0.law="jkr"',
          "interactions.0.surface_energy_J_per_m2=3.0"]


def _overrides(table, v):
    tool, soil = interaction_index(table, "soil", "tool"), interaction_index(table, "soil", "soil")
    return [f"interactions.{tool}.static_friction={v['friction']!r}", f'interactions.{soil}.law="jkr"',
            f"interactions.{soil}.surface_energy_J_per_m2={v['surface_energy']!r}"]


def _baseline(table):
    return {"friction": float(table["interactions"][interaction_index(table, "soil", "tool")]["static_friction"]),
            "surface_energy": 0.0}


TWO = Candidate(
    name=NAME, represents="soil sliding on the tool and cohesion between grains, switched on together",
    parameters={"friction": Parameter(DIMENSIONLESS, low=0.0, high=1.2, default=0.5, doc="soil-tool friction"),
                "surface_energy": Parameter("J/m^2", low=0.0, high=20.0, default=0.0, doc="soil-soil JKR energy")},
    levels={"friction": (0.6, 0.9), "surface_energy": (2.0, 5.0)}, overrides=_overrides, baseline=_baseline)
"""Two parameters of different units and scales (the box: friction 0.3-0.9, surface energy 0-5
J/m^2), both read by the stand-in: its draught is linear in each, with the term INTERACTION *
friction * surface energy * depth where they act on each other."""


@pytest.fixture
def fake(monkeypatch):
    """The runs replaced by the stand-in (tests/loop/test_loop.py's ``fake``)."""
    for mod in (trace_module, calibrate_module):
        monkeypatch.setattr(mod, "validate", stand_in.fake_validate)


@pytest.fixture
def registered():
    register_candidate(TWO)
    yield TWO
    CANDIDATES.pop(NAME, None)


def _analytic_effects(rows, friction, energy):
    """d simulated / d friction and d simulated / d surface energy of each row at these values
    (SI per unit): the stand-in's response differentiated by hand."""
    out = []
    for r in rows:
        k = dict(BASE)
        for o in r.overrides:
            key, value = o.split("=", 1)
            k[key] = float(value)
        d, v = 100 * k["opener.depth_m"], k["opener.speed_m_per_s"]
        if r.metric == "draught_mean_N":
            out.append([d * (1.5 + stand_in.INTERACTION * energy), d * (0.05 + stand_in.INTERACTION * friction)])
        else:
            out.append([-1.2 * d * v, 0.0])
    return np.array(out)


def _trace(tmp_path, hidden=(), candidates=None, **kw):
    data = load_measured(stand_in._data(tmp_path / "d", list(hidden)))
    return data, trace_module.trace(data, [TWO] if candidates is None else candidates, scene_set="paper",
                                    out_dir=tmp_path / "out", log=lambda m: None, **kw)


def test_morris_mu_is_the_analytic_slope_in_si_units_of_a_linear_two_parameter_response(fake, tmp_path,
                                                                                          monkeypatch):
    monkeypatch.setattr(stand_in, "NOISE", 0.0)
    data, tr = _trace(tmp_path)
    sig = tr.signatures[NAME]
    assert sig.method == trace_module.MORRIS and sig.trajectories == 2
    assert len(sig.design) == 2 * (2 + 1)  # r (k + 1) points
    assert sig.levels == {"friction": [0.9], "surface_energy": [5.0]}  # the box's far ends
    expected = _analytic_effects(data.rows, 0.0, 0.0)  # linear: the same everywhere in the box
    np.testing.assert_allclose(sig.slopes, expected, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(sig.mu_star, np.abs(expected), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(sig.sigma, 0.0, atol=1e-9)
    js = sig.describe()
    assert js["method"] == "morris" and js["trajectories"] == 2 and len(js["design"]) == 6
    assert np.allclose(np.array(js["mu_star"], dtype=float), np.abs(expected))
    assert js["box"] == {"friction": [0.3, 0.9], "surface_energy": [0.0, 5.0]}
    md = tr.markdown()
    assert f"Morris elementary effects (SALib; the slope is mu, the mean effect over the box) for {NAME}" in md
    assert f"{NAME}: its parameters act about linearly and each on its own" in md
    assert tr.describe()["morris"][NAME]["act_together_or_non_linearly"] == []


def test_two_catalogue_candidates_combined_get_the_same_morris_signature(fake, tmp_path, monkeypatch):
    """``candidates.combined`` of the tool friction and the cohesion: the same keys, levels and
    box as the user's candidate above, so the same analytic slopes."""
    from warpdem.loop.candidates import combined

    monkeypatch.setattr(stand_in, "NOISE", 0.0)
    both = combined(CANDIDATES["soil_tool_friction"], CANDIDATES["jkr_cohesion"])
    data, tr = _trace(tmp_path, candidates=[both])
    sig = tr.signatures[both.name]
    assert sig.method == "morris" and sig.candidate.names == ["soil_tool_friction.static_friction",
                                                               "jkr_cohesion.surface_energy"]
    np.testing.assert_allclose(sig.slopes, _analytic_effects(data.rows, 0.0, 0.0), rtol=1e-9, atol=1e-12)


def test_two_parameters_that_act_on_each_other_give_the_spread_of_their_elementary_effects(fake, tmp_path,
                                                                                            monkeypatch):
    """With the draught term friction x surface energy x depth, each parameter's elementary
    effect depends on where in the box the other one is: sigma is the standard deviation of the
    analytic effects at the design's points, and the report says the parameters act on each
    other or non-linearly."""
    monkeypatch.setattr(stand_in, "NOISE", 0.0)
    monkeypatch.setattr(stand_in, "INTERACTION", 1.0)
    data, tr = _trace(tmp_path)
    sig = tr.signatures[NAME]
    names = TWO.names
    effects = {n: [] for n in names}  # per parameter: rows x (one per trajectory)
    pts = [np.array([p[n] for n in names]) for p in sig.design]
    for t in range(sig.trajectories):
        for a, b in zip(pts[3 * t:3 * t + 2], pts[3 * t + 1:3 * t + 3]):
            (j,) = np.flatnonzero(a != b)  # one parameter moves per step
            effects[names[j]].append(_analytic_effects(data.rows, *a)[:, j])  # linear in it alone
    for j, n in enumerate(names):
        ee = np.stack(effects[n], axis=1)
        np.testing.assert_allclose(sig.slopes[:, j], ee.mean(axis=1), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(sig.mu_star[:, j], np.abs(ee).mean(axis=1), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(sig.sigma[:, j], ee.std(axis=1, ddof=1), rtol=1e-9, atol=1e-12)
    draught = [i for i, r in enumerate(data.rows) if r.metric == "draught_mean_N"]
    assert np.all(sig.sigma[draught] > 0.1 * sig.mu_star[draught])
    md = tr.markdown()
    assert f"{NAME}: its parameters act on each other or non-linearly" in md, md
    assert set(tr.describe()["morris"][NAME]["act_together_or_non_linearly"]) == set(names)


def test_a_hidden_two_parameter_candidate_is_ranked_first_and_both_values_are_recovered(fake, tmp_path, registered):
    """The whole catalogue and the user's candidate (registered: the trace's default takes every
    one); the data made with friction 0.3 -> 0.6 and surface energy 0 -> 3 J/m^2. The stand-in is
    linear in both, so mu is the exact slope up to the seed noise (0.004 N a run, against
    effects of 0.4-1.8 N per unit of friction over a step of 0.4 and 0.04-0.06 N per J/m^2 over
    a step of 3.3 J/m^2) and the fit's error is the weighted least-squares error it states: both
    values within 3 standard errors (a Gaussian error's 99.7 %), and those errors below 0.01
    and 0.3 J/m^2 (the measured noise over twelve rows)."""
    data, tr = _trace(tmp_path, HIDDEN, candidates=list(CANDIDATES))
    best = tr.best
    assert best is not None and best.candidate == NAME, tr.markdown()
    (friction, energy), (s_f, s_e) = best.implied, best.change_std
    assert abs(friction - 0.6) < 3 * s_f and s_f < 0.01
    assert abs(energy - 3.0) < 3 * s_e and s_e < 0.3
    assert best.explained_fraction > 0.99
    methods = tr.describe()["methods"]
    assert methods[NAME] == "morris"
    assert {m for k, m in methods.items() if k != NAME} == {"one-at-a-time"}
    assert "Signatures: one at a time" in tr.markdown()


def test_the_loop_calibrates_a_two_parameter_candidate_traced_by_morris(fake, tmp_path, registered):
    """The loop switches the candidate on and calibrates both parameters on the training split
    (the calibration's design starts with the scene's point and the Morris signature's points, whose runs
    exist): each
    value within 3 of its stated standard errors, as above, and those below 0.01 and 0.5 J/m^2;
    the held-out error falls to less than a tenth (the stand-in is linear in both, which the quadratic
    surface holds exactly)."""
    data = load_measured(stand_in._data(tmp_path / "d", HIDDEN))
    res = loop_module.close_loop(data, [NAME, "rolling_resistance"], scene_set="paper", out_dir=tmp_path / "out",
                                 stages=1, log=lambda m: None)
    cal = res.calibration
    assert res.trace.best.candidate == NAME and cal is not None and cal.candidate.name == NAME
    for name, true, bound in (("friction", 0.6, 0.01), ("surface_energy", 3.0, 0.5)):
        assert abs(cal.values[name] - true) < 3 * cal.std[name] and cal.std[name] < bound, (name, cal.values)
    assert cal.held_out_ratio < 0.1
    assert '"method": "morris"' in res.files["json"].read_text()
    sig = res.trace.signatures[NAME]
    assert cal.design[1:1 + len(sig.design)] == sig.design


def test_a_one_parameter_candidate_keeps_the_one_at_a_time_signature_bit_for_bit(fake, tmp_path):
    """The formula of the one-at-a-time signature written out: per level, the mean over the
    seeds of the switched run less the baseline run of the same seed; the slope the least
    squares through them from the row's own value."""
    data = load_measured(stand_in._data(tmp_path / "d", ["interactions.2.static_friction=0.75"]))
    base = trace_module.baseline_with_seeds(data, (1, 2), scene_set="paper", device="cpu", out_dir=tmp_path)
    cand = CANDIDATES["soil_tool_friction"]
    sig = trace_module.signature(data, cand, base, scene_set="paper", device="cpu", out_dir=tmp_path, seeds=[1, 2],
                                 sensitivity_trajectories=5)
    assert sig.method == trace_module.ONE_AT_A_TIME and sig.mu_star is None and sig.levels == {
        "static_friction": [0.6, 0.9]}
    own = 0.3
    changes = []
    for lv in (0.6, 0.9):
        on = trace_module.baseline_with_seeds(trace_module.with_candidate(data, cand, {"static_friction": lv}, "paper"),
                                              [1, 2], scene_set="paper", device="cpu", out_dir=tmp_path)
        changes.append([float(np.mean([v - b for v, b in zip(rr.per_seed, bb.per_seed)]))
                        for rr, bb in zip(on.rows, base.rows)])
    xs = np.array([0.6 - own, 0.9 - own])
    ys = np.array(changes)
    expected = np.array([float(np.dot(xs, ys[:, i]) / np.dot(xs, xs)) for i in range(len(data.rows))])
    assert np.array_equal(sig.slopes[:, 0], expected)
    assert sig.describe()["method"] == "one-at-a-time" and "mu_star" not in sig.describe()


def test_a_morris_signature_has_no_response_curve_and_its_change_is_linear(fake, tmp_path):
    _, tr = _trace(tmp_path)
    sig = tr.signatures[NAME]
    np.testing.assert_allclose(sig.change_at([0.2, 1.5]), sig.slopes @ [0.2, 1.5], rtol=1e-15)
    np.testing.assert_array_equal(sig.change_at([0.0, 0.0]), np.zeros(sig.slopes.shape[0]))
    with pytest.raises(ValueError, match="no one-at-a-time response curve"):
        sig.response(0, "friction", 0.5)


def test_a_row_without_a_value_at_one_point_has_no_slope(tmp_path, monkeypatch):
    """One design point gives no value for one row (a failed run): that row's slopes, mu* and
    sigma are NaN, and the fit drops it; every other row keeps its signature."""
    lost = ("opener.depth_m=0.008", "draught_mean_N")

    def validate(data, **kw):
        res = stand_in.fake_validate(data, **kw)
        for rr in res.rows:
            if rr.row.overrides[:1] == (lost[0],) and rr.row.metric == lost[1] and any(
                    o.startswith("interactions.2.static_friction=0.7") for o in rr.row.overrides):
                rr.simulated, rr.per_seed = None, [None] * len(rr.per_seed)
        return res

    monkeypatch.setattr(trace_module, "validate", validate)
    data, tr = _trace(tmp_path)
    sig = tr.signatures[NAME]
    i = next(k for k, r in enumerate(data.rows) if r.overrides == (lost[0],) and r.metric == lost[1])
    assert np.all(np.isnan(sig.slopes[i])) and np.all(np.isnan(sig.sigma[i]))
    others = [k for k in range(len(data.rows)) if k != i]
    assert np.all(np.isfinite(sig.slopes[others]))
    assert tr.ranking[0].n == len(tr.rows) - 1
    assert sig.describe()["slopes"][i] == [None, None]


def test_the_trajectories_set_the_design_and_reach_the_parallel_path(fake, tmp_path, monkeypatch):
    _, tr = _trace(tmp_path, sensitivity_trajectories=3)
    assert tr.signatures[NAME].trajectories == 3 and len(tr.signatures[NAME].design) == 3 * 3
    seen = {}

    def map_signatures(data, cands, baseline, **kw):
        seen.update(kw)
        opts = {k: v for k, v in kw.items() if k not in ("workers", "scheduler")}
        return [trace_module.signature_or_skip(data, c, baseline, **opts) for c in cands]

    monkeypatch.setattr(parallel_module, "map_signatures", map_signatures)
    _, par = _trace(tmp_path, sensitivity_trajectories=3, workers=2)
    assert seen["sensitivity_trajectories"] == 3
    assert np.array_equal(par.signatures[NAME].slopes, tr.signatures[NAME].slopes)


@pytest.fixture
def nothing_runs(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("a run started")
    monkeypatch.setattr(trace_module, "validate", refuse)


@pytest.mark.parametrize("bad", [1, 0, -3, 2.5, True, "2", None])
def test_a_bad_number_of_trajectories_is_refused_before_anything_runs(nothing_runs, tmp_path, bad, registered):
    data = load_measured(stand_in._data(tmp_path / "d", []))
    msg = r"sensitivity_trajectories = .*: must be a whole number >= 2"
    with pytest.raises(ConfigError, match=msg):
        trace_module.trace(data, [TWO], scene_set="paper", out_dir=tmp_path / "out", sensitivity_trajectories=bad)
    with pytest.raises(ConfigError, match=msg):
        loop_module.close_loop(data, [NAME], scene_set="paper", out_dir=tmp_path / "out", write_report=False,
                               sensitivity_trajectories=bad)
    with pytest.raises(ConfigError, match=msg):  # raised, not taken for a scene's refusal
        trace_module.signature_or_skip(data, TWO, None, scene_set="paper", device="cpu", out_dir=tmp_path,
                                       sensitivity_trajectories=bad)


def test_without_salib_a_candidate_of_two_parameters_is_refused_before_anything_runs(nothing_runs, tmp_path,
                                                                                    monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "SALib" else real(name, *a))
    data = load_measured(stand_in._data(tmp_path / "d", []))
    with pytest.raises(ConfigError, match=rf"candidates \['{NAME}'\]: .* need SALib"):
        trace_module.trace(data, [TWO, "soil_tool_friction"], scene_set="paper", out_dir=tmp_path / "out")


def test_the_command_line_option(nothing_runs, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(loop_module, "trace", trace_module.trace)
    path = stand_in._data(tmp_path / "d", [])
    assert main(["loop", str(path), "--scene-set", "paper", "--out", str(tmp_path / "out"),
                 "--sensitivity-trajectories", "1"]) == 2
    assert "sensitivity_trajectories = 1: must be a whole number >= 2" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["loop", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--sensitivity-trajectories R" in text and "Morris trajectories (SALib)" in text


def test_the_loop_command_names_the_trajectories():
    res = loop_module.LoopResult(trace=None, calibration=None, scene_set="paper", device="cpu",  # type: ignore
                                 out_dir=Path("o"), data_files=[Path("m.csv")], noise_seeds=[1, 2],
                                 sensitivity_trajectories=4)
    assert res.command.endswith("--sensitivity-trajectories 4")
    res.sensitivity_trajectories = 2
    assert "--sensitivity-trajectories" not in res.command
