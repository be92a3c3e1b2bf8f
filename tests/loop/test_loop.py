"""The loop's machinery end to end with the simulation replaced by a known response (each
condition's metrics a smooth function of the scene keys the candidates set, plus seed noise):
the baseline and noise seeds, the signatures, the ranking, the calibration on a training split
and the held-out error, the report files and the command line. The real simulation is
tests/loop/test_undeclared.py's."""
import csv
import dataclasses
import importlib
import json
import math
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest

from warpdem.cli import main
from warpdem.loop import NONE_BEYOND_NOISE
from warpdem.validation import COLUMNS, load_measured
from warpdem.validation.validate import RowResult, ValidationResult

trace_module = importlib.import_module("warpdem.loop.trace")
calibrate_module = importlib.import_module("warpdem.loop.calibrate")
loop_module = importlib.import_module("warpdem.loop.loop")

SCENE = Path(__file__).with_name("tiny_bin.toml")
BASE = {"opener.depth_m": 0.012, "opener.speed_m_per_s": 0.5, "interactions.2.static_friction": 0.3,
        "interactions.0.rolling_friction": 0.1, "interactions.0.static_friction": 0.6,
        "interactions.0.restitution": 0.6, "interactions.0.surface_energy_J_per_m2": 0.0,
        "interactions.2.surface_energy_J_per_m2": 0.0, "interactions.1.static_friction": 0.5}
CONDITIONS = ("", "opener.depth_m=0.008", "opener.speed_m_per_s=0.3", "opener.speed_m_per_s=0.8",
              "opener.depth_m=0.010", "opener.speed_m_per_s=0.6")
NOISE = 0.004
CHAOS = 0.0
"""Seed noise of the vertical force per J/m^2 of soil surface energy (N): a switched-on effect
that makes the runs scatter between seeds, as a cohesive soil breaking off in clods does."""
INTERACTION = 0.0
"""Draught term INTERACTION * tool friction * surface energy * depth (N per J/m^2 per cm): two
effects that act on each other, as the tool friction does on the soil a cohesion drags along."""


def response(overrides, seed) -> dict[str, float]:
    """The stand-in simulation: draught and vertical force of a condition (N)."""
    k = dict(BASE)
    for o in overrides:
        key, value = o.split("=", 1)
        if key in k:
            k[key] = float(value)
    d, v = 100 * k["opener.depth_m"], k["opener.speed_m_per_s"]
    mu_t, rr, mu_s = k["interactions.2.static_friction"], k["interactions.0.rolling_friction"], \
        k["interactions.0.static_friction"]
    e, g_s, g_t = k["interactions.0.restitution"], k["interactions.0.surface_energy_J_per_m2"], \
        k["interactions.2.surface_energy_J_per_m2"]
    rng = np.random.default_rng(zlib.crc32(repr((sorted(overrides), seed)).encode()))
    draught = d * (1 + 1.5 * mu_t + 0.4 * mu_s * d + 0.8 * rr * v * v) + 0.05 * g_s * d + 0.02 * g_t + (1 - e) * v
    draught += INTERACTION * mu_t * g_s * d
    vertical = d * (0.4 - 1.2 * mu_t * v + 0.2 * mu_s) - 0.6 * rr * d + 0.03 * g_t * v - 0.5 * (1 - e) * v * v
    return {"draught_mean_N": draught + rng.normal(scale=NOISE), "vertical_force_mean_N": vertical
            + rng.normal(scale=NOISE + CHAOS * g_s)}


def fake_validate(data, scene_set="cpu", device="cpu", out_dir="out", seeds=None, **kw):
    seed_list = [None] if not seeds else list(seeds)
    rows = []
    for r in data.rows:
        per = [response(r.overrides, s)[r.metric] for s in seed_list]
        rows.append(RowResult(row=r, simulated=float(np.mean(per)), per_seed=per))
    return ValidationResult(rows=rows, runs=[], scene_set=scene_set, device=device, out_dir=Path(out_dir),
                            seeds=seed_list)


@pytest.fixture
def fake(monkeypatch):
    for mod in (trace_module, calibrate_module):
        monkeypatch.setattr(mod, "validate", fake_validate)


def _data(folder: Path, hidden: list[str], noise: float = NOISE) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / SCENE.name).write_text(SCENE.read_text())
    rng = np.random.default_rng(11)
    rows = [COLUMNS]
    for c in CONDITIONS:
        true = response([o for o in (c, *hidden) if o], 7)
        for m, v in true.items():
            rows.append(["synthetic", "", "", SCENE.name, c, m, "value", repr(v + rng.normal(scale=noise)), "N",
                         repr(noise), "", "", ""])
    with (folder / "measured.csv").open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    return folder / "measured.csv"


def _traced(data, candidate: str, tmp_path: Path):
    """The stand-in's trace of ``candidate`` alone (no pairs) and its signature."""
    tr = trace_module.trace(data, [candidate], scene_set="paper", out_dir=tmp_path / "out", log=lambda m: None,
                            pair_candidates=0)
    return tr, tr.signatures[candidate]


def _calibrated(data, tr, sig, tmp_path: Path, **options):
    """The stand-in's calibration of ``sig``'s candidate from the trace ``tr``, weighed as the
    loop weighs it (the noise floor of the baseline's mean over all its seeds); ``options`` go to
    calibrate."""
    return calibrate_module.calibrate(data, sig.candidate, tr.baseline, trace_module.noise_floor(tr.baseline),
                                      signature=sig, scene_set="paper", out_dir=tmp_path / "out", log=lambda m: None,
                                      **options)


def test_a_hidden_soil_tool_friction_is_named_recovered_and_cuts_the_held_out_error(fake, tmp_path):
    data = load_measured(_data(tmp_path / "d", ["interactions.2.static_friction=0.75"]))
    res = loop_module.close_loop(data, scene_set="paper", out_dir=tmp_path / "out", log=lambda m: None)
    tr = res.trace
    assert tr.best is not None and tr.best.candidate == "soil_tool_friction", tr.markdown()
    assert tr.best.explained_fraction > 0.9
    assert "subsoil_density" in tr.skipped  # one layer: the report says why
    cal = res.calibration
    assert cal is not None and cal.candidate.name == "soil_tool_friction"
    mu, s = cal.values["static_friction"], cal.std["static_friction"]
    assert mu == pytest.approx(0.75, abs=0.05) and 0 < s < 0.05
    assert cal.test and cal.held_out_ratio < 0.5
    files = res.files
    assert set(files) == {"markdown", "json", "plot"}
    md = files["markdown"].read_text()
    assert "soil_tool_friction explains" in md and "## Calibration of soil_tool_friction" in md
    js = json.loads(files["json"].read_text())
    assert js["trace"]["ranking"][0]["candidate"] == "soil_tool_friction"
    assert js["calibration"]["held_out_ratio"] == pytest.approx(cal.held_out_ratio)


def test_every_validation_of_the_loop_packs_its_runs_and_draws_no_run_plots(fake, tmp_path, monkeypatch):
    """``worlds`` reaches every validation the loop runs (baseline, signatures, calibration
    points, the runs after), and the loop's runs draw no plots of their own unless asked."""
    seen = []

    def recording(*args, **kw):
        seen.append((kw.get("worlds"), kw.get("plots")))
        return fake_validate(*args, **kw)

    for mod in (trace_module, calibrate_module):
        monkeypatch.setattr(mod, "validate", recording)
    data = load_measured(_data(tmp_path / "d", ["interactions.2.static_friction=0.75"]))
    res = loop_module.close_loop(data, scene_set="paper", out_dir=tmp_path / "out", worlds=12, log=lambda m: None)
    assert res.calibration is not None and len(seen) > 20
    assert set(seen) == {(12, False)}
    assert res.command.endswith("--worlds 12")
    seen.clear()
    loop_module.close_loop(data, scene_set="paper", out_dir=tmp_path / "out", plots=True, calibrate_best=False,
                           log=lambda m: None)
    assert seen and set(seen) == {(None, True)}


def test_nothing_hidden_reports_no_candidate_beyond_noise_and_calibrates_nothing(fake, tmp_path):
    data = load_measured(_data(tmp_path / "d", []))
    res = loop_module.close_loop(data, scene_set="paper", out_dir=tmp_path / "out", log=lambda m: None)
    assert res.trace.best is None and res.trace.verdict == NONE_BEYOND_NOISE
    assert res.calibration is None
    assert NONE_BEYOND_NOISE in res.files["markdown"].read_text()


def test_two_hidden_effects_rank_both_above_the_rest(fake, tmp_path):
    data = load_measured(_data(tmp_path / "d", ["interactions.2.static_friction=0.6",
                                                "interactions.0.rolling_friction=0.5"]))
    tr = trace_module.trace(data, scene_set="paper", out_dir=tmp_path / "out", log=lambda m: None)
    top = {f.candidate for f in tr.ranking[:2]}
    assert top == {"soil_tool_friction", "rolling_resistance"}, tr.markdown()


TWO = ["interactions.2.static_friction={mu}", 'interactions.0.law="jkr"', "interactions.0.surface_energy_J_per_m2={g}"]


def _two(folder: Path, mu: float, g: float):
    return load_measured(_data(folder, [o.format(mu=mu, g=g) for o in TWO]))


def test_two_interacting_effects_are_found_beside_each_other_and_calibrated_together(fake, tmp_path, monkeypatch):
    monkeypatch.setattr(sys.modules[__name__], "INTERACTION", 1.0)
    res = loop_module.close_loop(_two(tmp_path / "d", 0.75, 3.0), scene_set="paper", out_dir=tmp_path / "out",
                                 log=lambda m: None)
    tr = res.trace
    assert tr.best.candidate == "soil_tool_friction" and tr.second.candidate == "jkr_cohesion", tr.markdown()
    assert res.switched_on == ["soil_tool_friction", "jkr_cohesion"] and len(res.stages) == 1
    cal = res.calibration
    assert cal.candidate.name == "soil_tool_friction + jkr_cohesion"
    assert cal.values["soil_tool_friction.static_friction"] == pytest.approx(0.75, abs=0.02)
    assert cal.values["jkr_cohesion.surface_energy"] == pytest.approx(3.0, abs=0.15)
    assert cal.held_out_ratio < 0.05
    assert "what is left with soil_tool_friction + jkr_cohesion calibrated is noise" in res.notes[-1]


def test_a_second_stage_traces_what_the_first_effect_leaves(fake, tmp_path, monkeypatch):
    """A strong interaction, with no pair run together (``pair_candidates=0``): the tool friction
    alone explains the residual beyond noise and nothing beside it does at the scene's values;
    traced again from the tool friction calibrated, the cohesion is found, and the two are
    calibrated together."""
    monkeypatch.setattr(sys.modules[__name__], "INTERACTION", 2.0)
    data = _two(tmp_path / "d", 1.1, 6.0)
    res = loop_module.close_loop(data, scene_set="paper", out_dir=tmp_path / "out", log=lambda m: None,
                                 pair_candidates=0)
    first, second = (s.trace for s in res.stages)
    assert first.best.candidate == "soil_tool_friction" and first.second is None, first.markdown()
    assert second.best.candidate == "jkr_cohesion", second.markdown()
    assert res.switched_on == ["soil_tool_friction", "jkr_cohesion"]
    cal = res.calibration
    assert cal.values["soil_tool_friction.static_friction"] == pytest.approx(1.1, abs=0.03)
    assert cal.values["jkr_cohesion.surface_energy"] == pytest.approx(6.0, abs=0.3)
    assert cal.held_out_ratio < 0.05
    md = res.files["markdown"].read_text()
    assert "## Stage 2: the trace again, from soil_tool_friction calibrated" in md
    js = json.loads(res.files["json"].read_text())
    assert js["switched_on"] == res.switched_on and len(js["stages"]) == 2 and "trace" in js["stages"][1]
    # one stage only: the tool friction alone, and the report says more than noise is left
    one = loop_module.close_loop(data, scene_set="paper", out_dir=tmp_path / "out", stages=1, log=lambda m: None,
                                 pair_candidates=0)
    assert one.switched_on == ["soil_tool_friction"] and len(one.stages) == 1
    assert "more stages (--stages) would trace it further" in one.notes[-1]


def test_two_interacting_effects_run_together_are_found_at_once(fake, tmp_path, monkeypatch):
    """The same strong interaction with the candidates that explain most run two at a time: the
    pair of tool friction and cohesion, fitted with its interaction, beats each alone and the best
    single candidate in BIC; both are switched on in the first stage and calibrated together."""
    monkeypatch.setattr(sys.modules[__name__], "INTERACTION", 2.0)
    data = _two(tmp_path / "d", 1.1, 6.0)
    res = loop_module.close_loop(data, scene_set="paper", out_dir=tmp_path / "out", log=lambda m: None)
    tr = res.trace
    assert tr.joint is not None and tr.joint.candidate == "soil_tool_friction + jkr_cohesion", tr.markdown()
    assert min(tr.joint_against.values()) > 2.0 and set(tr.joint_against) >= {"soil_tool_friction", "jkr_cohesion"}
    # the bilinear interaction of a 2^2 factorial is exact here: the fit finds both values
    assert tr.joint.implied == pytest.approx([1.1, 6.0], rel=0.05)
    assert [f.candidate for f in tr.picks] == ["soil_tool_friction", "jkr_cohesion"]
    assert "acting on each other" in tr.verdict
    assert res.switched_on == ["soil_tool_friction", "jkr_cohesion"] and len(res.stages) == 1
    cal = res.calibration
    assert cal.values["soil_tool_friction.static_friction"] == pytest.approx(1.1, abs=0.03)
    assert cal.values["jkr_cohesion.surface_energy"] == pytest.approx(6.0, abs=0.3)
    assert cal.held_out_ratio < 0.05
    js = json.loads(res.files["json"].read_text())
    assert js["trace"]["joint"] == tr.joint.candidate and js["trace"]["interacting"]
    assert "run together at the corner of their levels" in res.files["markdown"].read_text()
    # nothing hidden: what the first-ranked candidate leaves is noise, so no pair is run
    none = trace_module.trace(load_measured(_data(tmp_path / "n", [])), scene_set="paper", out_dir=tmp_path / "o",
                              log=lambda m: None)
    assert none.ranking[0].left_pvalue >= 0.05 and none.interacting == [] and none.joint is None


def test_with_workers_every_pair_goes_to_the_cluster_and_gives_what_one_after_another_gives(fake, tmp_path,
                                                                                             monkeypatch):
    """``workers`` sends the pairs to the cluster in one call, one task each
    (:func:`warpdem.loop.parallel.map_pairs`; here stand-ins that run each task in this process,
    where the stand-in response lives): the ten pairs of the five candidates that explain most,
    and the joint pick of one after another. tests/loop/test_parallel.py runs a pair in a real
    worker."""
    pytest.importorskip("distributed")
    parallel = importlib.import_module("warpdem.loop.parallel")
    sent = []

    def signatures_here(data, cands, baseline, *, workers, scheduler, **kw):
        return [trace_module.signature_or_skip(data, c, baseline, **kw) for c in cands]

    def pairs_here(data, pairs, baseline, *, workers, scheduler, **kw):
        sent.append([(a.candidate.name, b.candidate.name) for a, b in pairs])
        return [trace_module.interacting_pair(data, a, b, baseline, **kw) for a, b in pairs]

    monkeypatch.setattr(parallel, "map_signatures", signatures_here)
    monkeypatch.setattr(parallel, "map_pairs", pairs_here)
    monkeypatch.setattr(sys.modules[__name__], "INTERACTION", 2.0)
    data = _two(tmp_path / "d", 1.1, 6.0)
    par = trace_module.trace(data, scene_set="paper", out_dir=tmp_path / "par", workers=2, log=lambda m: None)
    seq = trace_module.trace(data, scene_set="paper", out_dir=tmp_path / "seq", log=lambda m: None)
    assert len(sent) == 1 and len(sent[0]) == math.comb(trace_module.PAIR_CANDIDATES, 2)
    assert list(par.pair_signatures) == list(seq.pair_signatures)
    assert par.joint is not None and par.joint.describe() == seq.joint.describe()


def test_the_seed_spread_of_the_switched_on_model_is_measured_from_its_signature_runs(fake, tmp_path, monkeypatch):
    """With cohesion the vertical force scatters between seeds by NOISE + CHAOS * surface energy:
    the spread is the sample spread over the three seeds of each signature level (2 and 5
    J/m^2), its variance averaged over the levels and pooled over the rows of each metric, which
    is recomputed here from the stand-in's own values; it is many times the baseline's for the
    vertical force and the baseline's NOISE for the draught; a setting of one seed has no spread,
    and the baseline's own stands in."""
    monkeypatch.setattr(sys.modules[__name__], "CHAOS", 0.05)
    data = load_measured(_data(tmp_path / "d", ['interactions.0.law="jkr"',
                                                "interactions.0.surface_energy_J_per_m2=3.0"]))
    tr, sig = _traced(data, "jkr_cohesion", tmp_path)
    assert sig.levels == {"surface_energy": [2.0, 5.0]}
    spread = trace_module.switched_spread(tr.baseline, [sig])
    for metric in ("vertical_force_mean_N", "draught_mean_N"):
        rows = [i for i, rr in enumerate(tr.baseline.rows) if rr.row.metric == metric]
        var = [np.var([response(with_row.overrides, s)[metric] for s in (None, 1, 2)], ddof=1)
               for lv in (2.0, 5.0)
               for with_row in [trace_module.with_candidate(data, sig.candidate, {"surface_energy": lv},
                                                            "paper").rows[i] for i in rows]]
        assert spread[rows] == pytest.approx(math.sqrt(np.mean(var)), rel=1e-9)
    vertical = [i for i, rr in enumerate(tr.baseline.rows) if rr.row.metric == "vertical_force_mean_N"]
    assert spread[vertical[0]] > 10 * tr.noise.simulation[vertical[0]]
    one_seed = dataclasses.replace(sig, spread=None)
    own = trace_module.switched_spread(tr.baseline, [one_seed])
    assert np.allclose(own, trace_module.noise_floor(tr.baseline).simulation)


def test_the_calibration_weighs_a_row_by_the_scatter_of_its_switched_on_runs(fake, tmp_path):
    """The vertical force of every training condition 0.3 N off (noise 0.004 N) pulls the
    calibrated tool friction away from 0.75; stated as the scatter of those rows' switched-on
    runs (seed_spread), they weigh next to nothing, and the draught alone brings the value back."""
    path = _data(tmp_path / "d", ["interactions.2.static_friction=0.75"])
    data = load_measured(path)
    train, _ = calibrate_module.split_conditions(data)
    off = [i for i in train if data.rows[i].metric == "vertical_force_mean_N"]
    table = list(csv.reader(path.open()))
    for i in off:
        table[1 + i][7] = repr(float(table[1 + i][7]) + 0.3)
    with path.open("w", newline="") as fh:
        csv.writer(fh).writerows(table)
    data = load_measured(path)
    tr, sig = _traced(data, "soil_tool_friction", tmp_path)
    plain = _calibrated(data, tr, sig, tmp_path)
    spread = np.zeros(len(data.rows))
    spread[off] = 100.0
    weighed = _calibrated(data, tr, sig, tmp_path, seed_spread=spread)
    assert abs(plain.values["static_friction"] - 0.75) > 0.05
    assert weighed.values["static_friction"] == pytest.approx(0.75, abs=0.02)
    # the errors before and after stay in units of the noise floor's sigma
    assert np.array_equal(weighed.sigma, plain.sigma)
    assert np.array_equal(weighed.sigma, trace_module.noise_floor(tr.baseline).total)


@pytest.mark.parametrize("key, bad", [("stages", 0), ("stages", -1), ("stages", 1.5), ("stages", True),
                                      ("refine", -1), ("refine", 0.5), ("pair_candidates", -1),
                                      ("pair_candidates", 2.5), ("pair_candidates", None), ("bed_scatter", "yes"),
                                      ("bed_scatter", 1)])
def test_bad_stages_and_refinements_are_refused_before_anything_runs(tmp_path, key, bad):
    from warpdem.errors import ConfigError

    with pytest.raises(ConfigError, match=key):
        loop_module.close_loop(_data(tmp_path / "d", []), scene_set="paper", out_dir=tmp_path / "out",
                               log=lambda m: None, **{key: bad})


def test_with_bed_scatter_the_trace_and_the_calibration_count_each_once_measured_bed(fake, tmp_path):
    """Rows stated far below the runs' seed spread (0.0005 N against the stand-in's 0.004 N):
    with ``bed_scatter`` the trace's noise floor and the calibration's sigma are
    :func:`noise_floor` with the bed term of the rows measured once (all of them here), wider
    than without it (no relative floor here); the hidden tool friction is still named and recovered, and the
    report's command says so."""
    data = load_measured(_data(tmp_path / "d", ["interactions.2.static_friction=0.75"], noise=0.0005))
    runs = dict(scene_set="paper", log=lambda m: None, pair_candidates=0, stages=1, min_relative_uncertainty=0.0)
    plain = loop_module.close_loop(data, out_dir=tmp_path / "plain", **runs)
    bed = loop_module.close_loop(data, out_dir=tmp_path / "bed", bed_scatter=True, **runs)
    _, apart = trace_module.split_seeds([s for s in bed.trace.baseline.seeds if s is not None], None)
    want = trace_module.noise_floor(bed.trace.baseline, 0.0, averaged=len(apart), bed_scatter=True)
    assert np.array_equal(bed.trace.noise.total, want.total) and bed.trace.noise.bed_scatter
    assert not plain.trace.noise.bed_scatter
    assert np.array_equal(bed.calibration.sigma,
                          trace_module.noise_floor(bed.trace.baseline, 0.0, bed_scatter=True).total)
    forces = [i for i, r in enumerate(data.rows) if r.metric.endswith("_N")]
    assert all(bed.trace.noise.total[i] > 1.5 * plain.trace.noise.total[i] for i in forces)
    for res in (plain, bed):
        assert res.trace.pick.candidate == "soil_tool_friction", res.trace.markdown()
        assert res.calibration.values["static_friction"] == pytest.approx(0.75, abs=0.05)
    assert "--bed-scatter" in bed.command and "--bed-scatter" not in plain.command


def test_the_refined_calibration_lays_its_design_about_the_first_optimum(fake, tmp_path, monkeypatch):
    """The refinement runs a new design in a box about the first optimum (a quarter of each
    range to either side) and fits the surfaces inside it; both values stay recovered."""
    monkeypatch.setattr(sys.modules[__name__], "INTERACTION", 2.0)
    data = _two(tmp_path / "d", 1.1, 6.0)
    got = {r: loop_module.close_loop(data, scene_set="paper", out_dir=tmp_path / "out", refine=r,
                                     log=lambda m: None).calibration for r in (0, 1)}
    assert len(got[1].design) > len(got[0].design)
    mu0, g0 = got[0].values["soil_tool_friction.static_friction"], got[0].values["jkr_cohesion.surface_energy"]
    for d in got[1].design[len(got[0].design):]:
        assert abs(d["soil_tool_friction.static_friction"] - mu0) <= 0.25 * 1.2 + 1e-9
        assert abs(d["jkr_cohesion.surface_energy"] - g0) <= 0.25 * 20.0 + 1e-9
    for c in got.values():
        assert c.values["soil_tool_friction.static_friction"] == pytest.approx(1.1, abs=0.03)
        assert c.values["jkr_cohesion.surface_energy"] == pytest.approx(6.0, abs=0.3)


def test_the_noise_floor_pools_the_seed_spread_per_metric(fake, tmp_path):
    data = load_measured(_data(tmp_path / "d", []))
    base = trace_module.baseline_with_seeds(data, (1, 2, 3), scene_set="paper", device="cpu", out_dir=tmp_path)
    assert base.seeds == [None, 1, 2, 3] and all(len(r.per_seed) == 4 for r in base.rows)
    noise = trace_module.noise_floor(base, 0.0)
    draught = [i for i, r in enumerate(base.rows) if r.row.metric == "draught_mean_N"]
    assert len({noise.simulation[i] for i in draught}) == 1  # one pooled value per metric
    assert noise.simulation[draught[0]] == pytest.approx(NOISE, rel=0.5)
    expected = math.sqrt(NOISE**2 + noise.simulation[0] ** 2 / 4)
    assert noise.total[0] == pytest.approx(expected)


def test_the_noise_floor_pools_the_replicates_spread_per_metric(fake, tmp_path):
    """Rows that give three replicates and no uncertainty: each row's measurement sigma is the
    standard error of the replicates with their variance pooled over the rows of its metric,
    computed here by hand; a row whose replicates happen to agree takes the pooled spread, not
    its own; rows with a stated uncertainty keep it and stay out of the pool. As the yardstick
    after a calibration (``bed_scatter``), a row measured once is one bed: its u is at least one
    run's seed spread (the row stated far below it takes the spread, the row stated far above it
    keeps its own), and rows of replicates keep their standard error."""
    path = _data(tmp_path / "d", [])
    table = list(csv.reader(path.open()))
    header = table[0]
    col_u, col_rep, col_m = header.index("uncertainty"), header.index("replicates"), header.index("metric")
    rng = np.random.default_rng(3)
    replicates: dict[int, np.ndarray] = {}
    stated = {1: "1e-6", 3: "1.0"}  # below and above one run's seed spread
    for k, line in enumerate(table[1:]):
        if k in stated:  # stated: kept
            line[col_u] = stated[k]
            continue
        reps = float(line[header.index("value")]) + rng.normal(scale=0.05, size=3)
        if k == 2:
            reps = np.full(3, reps[0]) + np.array([0.0, 1e-6, -1e-6])  # three replicates that agree
        replicates[k] = reps
        line[col_u], line[col_rep] = "", ";".join(repr(float(v)) for v in reps)
    with path.open("w", newline="") as fh:
        csv.writer(fh).writerows(table)
    data = load_measured(path)
    base = trace_module.baseline_with_seeds(data, (1, 2), scene_set="paper", device="cpu", out_dir=tmp_path)
    noise = trace_module.noise_floor(base, 0.0)
    for k, line in enumerate(table[1:]):
        if k in stated:
            assert noise.measurement[k] == pytest.approx(float(line[col_u]))
            continue
        same = [j for j in replicates if table[1 + j][col_m] == line[col_m]]
        pooled = np.mean([np.var(replicates[j], ddof=1) for j in same])
        assert noise.measurement[k] == pytest.approx(math.sqrt(pooled / 3), rel=1e-9)
    assert noise.measurement[2] > 100 * np.std(replicates[2], ddof=1)
    bed = trace_module.noise_floor(base, 0.0, bed_scatter=True)
    n, s = len(base.seeds), noise.simulation
    assert s[1] > 1e-4 and s[3] < 0.1  # the stated values lie on either side of one run's spread
    for k in range(len(table) - 1):
        u = max(noise.measurement[k], s[k]) if k in stated else noise.measurement[k]
        assert bed.total[k] == pytest.approx(math.sqrt(u**2 + s[k] ** 2 / n), rel=1e-12)
    # the bed's own spread beside the mean's: sqrt(s^2 + s^2 / n) = sqrt(n + 1) times the mean's alone
    assert bed.total[1] == pytest.approx(math.sqrt(n + 1) * noise.total[1], rel=1e-6)
    assert bed.total[3] == noise.total[3]


def test_the_command_line(fake, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(loop_module, "trace", trace_module.trace)
    path = _data(tmp_path / "d", ["interactions.2.static_friction=0.75"])
    out = tmp_path / "out"
    assert main(["loop", str(path), "--scene-set", "paper", "--out", str(out),
                 "--candidates", "soil_tool_friction,rolling_resistance"]) == 0
    text = capsys.readouterr().out
    assert "soil_tool_friction explains" in text and "calibrated soil_tool_friction" in text
    assert (out / "loop.md").is_file() and (out / "loop.json").is_file()
    # the held-out conditions named instead of chosen
    named = ["opener.depth_m=0.008", "tiny_bin.toml:opener.speed_m_per_s=0.8"]
    assert main(["loop", str(path), "--scene-set", "paper", "--out", str(out), "--candidates", "soil_tool_friction",
                 *(a for c in named for a in ("--hold-out", c))]) == 0
    js = json.loads((out / "loop.json").read_text())
    held = [r["label"] for r in js["calibration"]["rows"] if r["split"] == "held-out"]
    assert len(held) == 4 and all("opener.depth_m=0.008" in x or "opener.speed_m_per_s=0.8" in x for x in held)
    assert "--hold-out opener.depth_m=0.008 --hold-out tiny_bin.toml:opener.speed_m_per_s=0.8" in js["command"]
    assert main(["loop", str(path), "--candidates", "bogus"]) == 2
    assert "candidates ['bogus']: unknown" in capsys.readouterr().err
    assert main(["loop", str(path), "--scene-set", "paper", "--hold-out", "opener.depth_m=0.5"]) == 2
    assert "held_out condition 'opener.depth_m=0.5': none of the data's conditions" in capsys.readouterr().err


def test_the_report_says_when_the_held_out_error_rose(fake, tmp_path):
    """The same calibration with its held-out residuals after doubled, and then halved: the
    report says the error rose only where the ratio is above one."""
    data = load_measured(_data(tmp_path / "d", ["interactions.2.static_friction=0.75"]))
    tr, sig = _traced(data, "soil_tool_friction", tmp_path)
    cal = _calibrated(data, tr, sig, tmp_path)
    for factor, rose in ((2.0, True), (0.5, False)):
        after = cal.residual_before.copy()
        after[cal.test] *= factor
        worse = dataclasses.replace(cal, residual_after=after)
        assert worse.held_out_ratio == pytest.approx(factor)
        assert ("The held-out error rose" in worse.markdown()) is rose


def test_the_report_says_when_the_held_out_rows_showed_only_noise_before(fake, tmp_path):
    """Held-out rows half a sigma off before the calibration: their chi-square p-value is the
    closed form for four degrees of freedom, exp(-x/2) (1 + x/2), above alpha, and the report says
    their ratio says little; the hidden tool friction's own held-out rows, far beyond noise, are
    not noted."""
    data = load_measured(_data(tmp_path / "d", ["interactions.2.static_friction=0.75"]))
    tr, sig = _traced(data, "soil_tool_friction", tmp_path)
    cal = _calibrated(data, tr, sig, tmp_path)
    assert cal.held_out_before_pvalue < 1e-6 and "show no more than noise" not in cal.markdown()
    before = cal.residual_before.copy()
    before[cal.test] = 0.5 * cal.sigma[cal.test]
    quiet = dataclasses.replace(cal, residual_before=before)
    assert len(cal.test) == 4
    x = 4 * 0.25
    assert quiet.held_out_before_pvalue == pytest.approx(math.exp(-x / 2) * (1 + x / 2), rel=1e-12)
    assert "show no more than noise" in quiet.markdown()


def test_the_noise_the_runs_after_leave_is_the_yardstick_of_a_model_that_scatters(fake, tmp_path, monkeypatch):
    """A cohesion whose vertical force scatters between seeds by NOISE + CHAOS * surface energy:
    the sigma that noise alone leaves after is the measurement's, the runs after's own seed
    scatter over their five seeds (pooled per metric) and the relative floor, recomputed here from
    the stand-in's values; on the held-out rows it is many times the baseline's noise floor, and
    the report gives the RMS residual/σ it alone would leave and whether the error after is
    within it."""
    monkeypatch.setattr(sys.modules[__name__], "CHAOS", 0.05)
    data = load_measured(_data(tmp_path / "d", ['interactions.0.law="jkr"',
                                                "interactions.0.surface_energy_J_per_m2=3.0"]))
    tr, sig = _traced(data, "jkr_cohesion", tmp_path)
    cal = _calibrated(data, tr, sig, tmp_path)
    seeds = (None, 1, 2, 3, 4)
    assert cal.after.seeds == list(seeds)
    switched = trace_module.with_candidate(data, sig.candidate, cal.values, "paper")
    for metric in ("vertical_force_mean_N", "draught_mean_N"):
        rows = [i for i, r in enumerate(data.rows) if r.metric == metric]
        var = np.mean([np.var([response(switched.rows[i].overrides, s)[metric] for s in seeds], ddof=1)
                       for i in rows])
        for i in rows:  # each row measured once: one bed, which scatters as one run of the model does
            assert not data.rows[i].replicates
            want = math.sqrt(max(NOISE**2, var) + var / len(seeds) + (0.01 * data.rows[i].value) ** 2)
            assert cal.after_sigma[i] == pytest.approx(want, rel=1e-9)
    rms = math.sqrt(np.mean([(cal.after_sigma[i] / cal.sigma[i]) ** 2 for i in cal.test]))
    assert cal.held_out_noise_rms == pytest.approx(rms, rel=1e-12) and rms > 3
    z = np.array([cal.residual_after[i] / cal.after_sigma[i] for i in cal.test])
    assert cal.held_out_after_pvalue == pytest.approx(trace_module.noise_pvalue(z), rel=1e-12)
    said = "within that noise" if cal.held_out_after_pvalue >= cal.alpha else "more than that noise"
    assert f"RMS residual/σ {rms:.3g}; against it, the held-out residual after is {said}" in cal.markdown()
    assert cal.describe()["held_out_noise_rms"] == pytest.approx(rms)


def test_a_training_split_of_one_condition_is_noted(fake, tmp_path):
    """Training on the rows of one condition (as the papers' data split: every other row a trend
    over held-out conditions) is said in the report; the default split of six conditions is not."""
    data = load_measured(_data(tmp_path / "d", ["interactions.2.static_friction=0.75"]))
    tr, sig = _traced(data, "soil_tool_friction", tmp_path)
    first = data.key(data.rows[0].condition)
    one = [i for i, r in enumerate(data.rows) if data.key(r.condition) == first]
    rest = [i for i in range(len(data.rows)) if i not in one]
    alone = _calibrated(data, tr, sig, tmp_path, train=one, test=rest)
    split = _calibrated(data, tr, sig, tmp_path)
    assert any("every training row is of one condition" in n for n in alone.notes)
    assert "every training row is of one condition" in alone.markdown()
    assert not any("one condition" in n for n in split.notes)
    assert not any("do not determine it" in n for n in split.notes)  # 0.75 within a few hundredths


def test_a_value_the_training_rows_do_not_determine_is_noted(fake, tmp_path, monkeypatch):
    """A candidate the stand-in's forces do not feel (bond strength; the simulation without seed
    noise, so its response is flat): the surfaces' gradient vanishes, the calibration's standard
    error is no narrower than a uniform spread over its range (range / sqrt(12)), and the report
    says the training rows do not determine it."""
    data = load_measured(_data(tmp_path / "d", []))
    monkeypatch.setattr(sys.modules[__name__], "NOISE", 0.0)
    tr, sig = _traced(data, "bond_strength", tmp_path)
    cal = _calibrated(data, tr, sig, tmp_path)
    (lo, hi), = sig.candidate.bounds()
    assert cal.std["bond_strength"] >= (hi - lo) / math.sqrt(12.0)
    assert "bond_strength: its uncertainty" in cal.markdown() and "do not determine it" in cal.markdown()


def test_help_documents_the_data_format_and_the_candidates(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["loop", "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert "source, table, experiment, scene, overrides, metric, kind" in text
    assert "soil_tool_friction" in text and "jkr_cohesion" in text


def test_candidates_the_trace_cannot_tell_apart_are_each_calibrated_and_the_training_rows_decide(fake, tmp_path,
                                                                                               monkeypatch):
    """Data of a hidden tool friction, the trace told (as for the small bin's data, where the two
    move the forces almost alike) that the tool adhesion is as good: each is calibrated on the
    training rows, the friction's runs after fit them far better, and it is switched on; the
    report says so with the two scores. The scores recomputed from the calibrations' own
    residuals: chi-square over the training rows plus k ln n."""
    monkeypatch.setattr(trace_module.Trace, "indistinct", property(lambda self: ["jkr_tool_adhesion"]))
    data = load_measured(_data(tmp_path / "d", ["interactions.2.static_friction=0.75"]))
    res = loop_module.close_loop(data, ["jkr_tool_adhesion", "soil_tool_friction"], scene_set="paper",
                                 out_dir=tmp_path / "out", log=lambda m: None, pair_candidates=0)
    assert res.switched_on == ["soil_tool_friction"] and res.calibration.candidate.name == "soil_tool_friction"
    assert res.calibration.values["static_friction"] == pytest.approx(0.75, abs=0.05)
    said = next(n for n in res.notes if n.startswith("the trace cannot tell"))
    tr = res.trace
    scores = {}
    for name in ("soil_tool_friction", "jkr_tool_adhesion"):
        cal = _calibrated(data, tr, tr.signatures[name], tmp_path,
                          seed_spread=trace_module.switched_spread(tr.baseline, [tr.signatures[name]]))
        rows = cal.train
        scores[name] = sum((cal.residual_after[i] / cal.sigma[i]) ** 2 for i in rows) + math.log(len(rows))
        assert f"{scores[name]:.3g} with {name}" in said
    assert scores["soil_tool_friction"] < scores["jkr_tool_adhesion"]
    assert said.endswith(": soil_tool_friction is switched on")


def test_at_a_second_stage_indistinct_candidates_are_each_calibrated_beside_the_first(fake, tmp_path, monkeypatch):
    """The second stage of the strong interaction (the cohesion found from the tool friction
    calibrated), the trace told that the tool adhesion, and the tool friction already switched
    on, are as good as the cohesion: the adhesion and the cohesion are each calibrated together
    with the friction, and the training rows keep the cohesion. The scores recomputed from the
    two joint calibrations: chi-square over the training rows plus 2 ln n."""
    monkeypatch.setattr(sys.modules[__name__], "INTERACTION", 2.0)

    def rivals(self):
        return ["soil_tool_friction", "jkr_tool_adhesion"] if self.best.candidate == "jkr_cohesion" else []
    monkeypatch.setattr(trace_module.Trace, "indistinct", property(rivals))
    data = _two(tmp_path / "d", 1.1, 6.0)
    res = loop_module.close_loop(data, scene_set="paper", out_dir=tmp_path / "out", log=lambda m: None,
                                 pair_candidates=0)
    assert res.switched_on == ["soil_tool_friction", "jkr_cohesion"]
    said = next(n for n in res.notes if n.startswith("stage 2: the trace cannot tell"))
    assert "tell jkr_cohesion from jkr_tool_adhesion (BIC" in said  # what is on already is no rival
    scores = {name: float(said.split(f" with {name} (")[0].rsplit(" ", 1)[-1])
              for name in ("jkr_cohesion", "jkr_tool_adhesion")}
    assert scores["jkr_cohesion"] < scores["jkr_tool_adhesion"]
    assert said.endswith(": jkr_cohesion is switched on")
    cal = res.calibration
    assert cal.candidate.name == "soil_tool_friction + jkr_cohesion"
    assert cal.values["jkr_cohesion.surface_energy"] == pytest.approx(6.0, abs=0.3)
    assert scores["jkr_cohesion"] == pytest.approx(
        sum((cal.residual_after[i] / cal.sigma[i]) ** 2 for i in cal.train) + 2 * math.log(len(cal.train)), rel=5e-3)


def test_a_second_effect_the_trace_picks_beside_one_hidden_is_left_off_where_the_training_rows_say_so(
        fake, tmp_path, monkeypatch):
    """Only the tool friction hidden; the trace made to pick the rolling resistance beside it (as
    a pair's fit to the noise of two levels can): the two together and each alone are calibrated,
    and the training rows keep the tool friction alone. The scores recomputed from the kept
    calibration: chi-square over the training rows plus ln n."""
    real = trace_module.Trace.picks

    def with_rolling(self):
        picked = real.fget(self)
        extra = next(f for f in self.ranking if f.candidate == "rolling_resistance")
        return picked if len(picked) > 1 else [*picked, extra]
    monkeypatch.setattr(trace_module.Trace, "picks", property(with_rolling))
    data = load_measured(_data(tmp_path / "d", ["interactions.2.static_friction=0.75"]))
    res = loop_module.close_loop(data, scene_set="paper", out_dir=tmp_path / "out", log=lambda m: None)
    said = next(n for n in res.notes if n.startswith("the trace picks soil_tool_friction and rolling_resistance"))
    scores = {name: float(said.split(f" with {name} (")[0].rsplit(" ", 1)[-1])
              for name in ("soil_tool_friction + rolling_resistance", "soil_tool_friction", "rolling_resistance")}
    assert scores["soil_tool_friction"] < scores["soil_tool_friction + rolling_resistance"] < scores[
        "rolling_resistance"], said
    assert said.endswith(": soil_tool_friction is switched on")
    assert res.switched_on == ["soil_tool_friction"]
    cal = res.calibration
    assert cal.candidate.name == "soil_tool_friction"
    assert cal.values["static_friction"] == pytest.approx(0.75, abs=0.05) and cal.held_out_ratio < 0.5
    assert scores["soil_tool_friction"] == pytest.approx(
        sum((cal.residual_after[i] / cal.sigma[i]) ** 2 for i in cal.train) + math.log(len(cal.train)), rel=5e-3)


def test_the_training_rows_decide_between_calibrations_over_the_rows_every_one_has():
    """A row one calibration's runs gave no value on is left out of every score; a parameter more
    costs ln n."""
    def fake_cal(after, values):
        n = len(after)
        return calibrate_module.Calibration(
            candidate=None, train=list(range(n)), test=[], values=values, std={}, at_bound=[], design=[],
            reduced_chi2=1.0, residual_before=np.zeros(n), residual_after=np.array(after, dtype=float),
            sigma=np.ones(n), measured=np.ones(n), metrics=["m"] * n, labels=["r"] * n)
    cals = {"a": fake_cal([1.0, 1.0, np.nan, 1.0], {"x": 1.0}),
            "b": fake_cal([0.9, 0.9, 9.0, 0.9], {"x": 1.0, "y": 2.0}),
            "c": fake_cal([1.2, 1.2, 0.0, 1.2], {"x": 1.0})}
    keep, cal, said = loop_module._decided_by_training([[n] for n in cals], lambda ns: (lambda refine: cals[ns[0]]),
                                                       "the trace cannot tell a from b, c (BIC within 2)")
    # over rows 0, 1, 3: a 3 + ln 3 = 4.10, b 2.43 + 2 ln 3 = 4.63 (the closest fit, one parameter more), c 5.42
    assert keep == ["a"] and cal is cals["a"]
    assert f"{3 + math.log(3):.3g} with a" in said and f"{2.43 + 2 * math.log(3):.3g} with b" in said
    assert "over 3 rows: a is switched on" in said


def test_before_and_after_are_of_the_rows_that_have_both():
    """A held-out row whose runs after gave no value (a failed run) leaves both errors, and so
    their ratio, to the rows that have a value after; with none, the ratio is not stated."""
    n = 4
    cal = calibrate_module.Calibration(
        candidate=None, train=[0], test=[1, 2, 3], values={}, std={}, at_bound=[], design=[], reduced_chi2=1.0,
        residual_before=np.array([1.0, 2.0, 4.0, 8.0]), residual_after=np.array([0.5, 1.0, np.nan, 2.0]),
        sigma=np.ones(n), measured=np.ones(n), metrics=["m"] * n, labels=["r"] * n)
    h = cal.held_out()
    assert h["before"]["all"]["n"] == h["after"]["all"]["n"] == 2
    assert cal.held_out_ratio == pytest.approx(math.sqrt((1 + 4) / 2) / math.sqrt((4 + 64) / 2))
    none = dataclasses.replace(cal, residual_after=np.full(n, np.nan))
    assert none.held_out_ratio is None and none.held_out()["after"]["all"]["rms_normalised"] is None
