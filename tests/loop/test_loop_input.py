"""The options of the loop and of validate, bad values fuzzed: through the Python API
(:func:`warpdem.loop.loop.close_loop`, :func:`warpdem.loop.trace.trace`,
:func:`warpdem.validation.validate`) and the command line (``warpdem loop``, ``warpdem
validate``) each is refused with a :class:`ConfigError` (or argparse's error) naming the key and
what is allowed before anything runs: the run function fails the test if called and no run
folder is made. Good values reach the runs."""
from __future__ import annotations

import importlib
import math
from pathlib import Path

import pytest
from helpers import one_line_error
from undeclared import measured_csv

from warpdem.cli import main
from warpdem.errors import ConfigError
from warpdem.loop import CANDIDATES
from warpdem.validation import COLUMNS, load_measured

hypothesis = pytest.importorskip("hypothesis")
st = hypothesis.strategies

trace_module = importlib.import_module("warpdem.loop.trace")
loop_module = importlib.import_module("warpdem.loop.loop")
validate_module = importlib.import_module("warpdem.validation.validate")

SCENE_SEED = 0
"""The seed tiny_bin.toml sets: the baseline's own run."""
MAX_SEED = 2**63 - 1
"""The scene's declared range of ``seed`` ends here (the range check compares whole numbers
exactly: 2**63 - 1 is in it, 2**63 is not, though both read as the same float)."""
SETTINGS = dict(deadline=None, derandomize=True, database=None,
                suppress_health_check=[hypothesis.HealthCheck.function_scoped_fixture])
CONDITIONS = ("", "opener.depth_m=0.008", "opener.speed_m_per_s=0.3", "opener.speed_m_per_s=0.8")


def _csv(folder: Path, kinds: tuple[str, ...] | None = None) -> Path:
    return measured_csv(folder, CONDITIONS, kinds)


class Reached(Exception):
    """The checks passed: the runs would start here."""


@pytest.fixture
def nothing_runs(monkeypatch):
    """Any run fails the test; the trace (after close_loop's checks) raises :class:`Reached`."""
    def refuse(*args, **kwargs):
        pytest.fail("a run started")
    monkeypatch.setattr(validate_module, "_run_condition", refuse)
    monkeypatch.setattr("warpdem.run.run_experiment", refuse)
    monkeypatch.setattr("warpdem.sweep.folder.run_in_folder", refuse)


@pytest.fixture
def data_file(tmp_path):
    return _csv(tmp_path / "data")


def _reach_trace(monkeypatch):
    def reached(*args, **kwargs):
        raise Reached
    monkeypatch.setattr(loop_module, "trace", reached)


# --------------------------------------------------------------------------------------------
# what each option allows, written out here
# --------------------------------------------------------------------------------------------

def _whole(v, low):
    return isinstance(v, int) and not isinstance(v, bool) and v >= low


def _seeds_ok(v):
    return (isinstance(v, (list, tuple)) and all(_whole(s, 0) and s <= MAX_SEED for s in v)
            and len(set(v)) == len(v))


def _real_in(v, lo, hi, lo_open, hi_open):
    return (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi))


ALLOWED = {
    "stages": lambda v: _whole(v, 1),
    "refine": lambda v: _whole(v, 0),
    "holdout_every": lambda v: _whole(v, 2) and v <= len(CONDITIONS),  # else no condition is held out
    "design_points": lambda v: v is None or _whole(v, 1),
    "alpha": lambda v: _real_in(v, 0, 1, True, True),
    "min_relative_uncertainty": lambda v: _real_in(v, 0, 1, False, False),
    "noise_seeds": lambda v: _seeds_ok(v) and SCENE_SEED not in v and len(v) >= 1,  # one left for the residual
    "signature_seeds": lambda v: v is None or (_seeds_ok(v) and set(v) < {1, 2, 3, 4}),
    "candidates": lambda v: v is None or (isinstance(v, list) and bool(v) and all(c in CANDIDATES for c in v)
                                          and len(set(v)) == len(v)),
    "scene_set": lambda v: v in ("paper", "cpu", "smoke"),
    "calibrate_best": lambda v: isinstance(v, bool),
    "frame_stride": lambda v: v is None or _whole(v, 1),
    "workers": lambda v: v is None or _whole(v, 1),
}
"""Option -> whether a value is allowed (the other options at their defaults: noise seeds 1 to 4)."""

ANY = st.one_of(st.none(), st.booleans(), st.integers(-5, 5), st.sampled_from([2**53, 2**63, 2**64, 10**30]),
                st.floats(allow_nan=True, allow_infinity=True), st.sampled_from(["", "2", "cpu", "0.05"]),
                st.lists(st.integers(-3, 4), max_size=3))
SEEDS = st.lists(st.one_of(st.integers(-2, 4), st.sampled_from([2**53, MAX_SEED, MAX_SEED + 1, 1.0, 1.5, True, "1"])),
                 max_size=4)
VALUES = {
    "stages": ANY, "refine": ANY, "holdout_every": ANY, "design_points": ANY,
    "alpha": ANY | st.floats(-1, 2), "min_relative_uncertainty": ANY | st.floats(-1, 2),
    "noise_seeds": SEEDS | ANY, "signature_seeds": SEEDS | ANY,
    "candidates": st.none() | st.lists(st.sampled_from([*CANDIDATES, "friction", "", "soil tool friction"]),
                                       max_size=3) | ANY,
    "scene_set": st.sampled_from(["paper", "cpu", "smoke", "CPU", "gpu", ""]) | ANY,
    "calibrate_best": ANY, "frame_stride": ANY, "workers": st.none() | st.just(1) | ANY,
}


@hypothesis.settings(max_examples=150, **SETTINGS)
@hypothesis.given(key=st.sampled_from(sorted(VALUES)), value=st.data())
def test_each_option_of_close_loop_is_refused_out_of_range_before_anything_runs(nothing_runs, monkeypatch,
                                                                                 tmp_path, data_file, key, value):
    v = value.draw(VALUES[key])
    hypothesis.assume(key != "workers" or v is None or not _whole(v, 2))  # several: Dask starts (the trace's)
    _reach_trace(monkeypatch)
    out = tmp_path / "out"
    if ALLOWED[key](v):
        with pytest.raises(Reached):
            loop_module.close_loop(data_file, **{"scene_set": "paper", "out_dir": out, "write_report": False,
                                                     "log": lambda m: None, key: v})
    else:
        with pytest.raises(ConfigError) as info:
            loop_module.close_loop(data_file, **{"scene_set": "paper", "out_dir": out, "write_report": False,
                                                     "log": lambda m: None, key: v})
        msg = str(info.value)
        names = {"scene_set": "scene set", "candidates": "candidates"}.get(key, key)
        assert names in msg, (key, v, msg)
        assert "\n" not in msg
    assert not out.exists()


BAD_LOOP = [
    # (option, value, what the message says)
    ("stages", 0, "stages = 0: must be a whole number >= 1"),
    ("refine", -1, "refine = -1: must be a whole number >= 0"),
    ("refine", 1.0, "refine = 1.0: must be a whole number"),
    ("holdout_every", 1, "holdout_every = 1: must be a whole number >= 2"),
    ("holdout_every", 2.5, "holdout_every = 2.5: must be a whole number >= 2"),  # else: a split of i % 2.5
    ("held_out", ["opener.depth_m=0.5"], "held_out condition 'opener.depth_m=0.5': none of the data's conditions"),
    ("held_out", "opener.depth_m=0.01", "held_out = 'opener.depth_m=0.01': must be a list"),  # else: per character
    ("design_points", 0, "design_points = 0: must be a whole number >= 1"),  # else: no quasi-random point
    ("design_points", -3, "design_points = -3: must be a whole number >= 1"),  # else: silently none
    ("alpha", 1.5, "alpha = 1.5: must be a number in (0, 1)"),
    ("alpha", math.nan, "alpha = nan: must be a number in (0, 1)"),  # else: nothing beyond noise, silently
    ("alpha", "0.05", "alpha = '0.05': must be a number"),
    ("min_relative_uncertainty", -0.1, "min_relative_uncertainty = -0.1: must be a number in [0, 1]"),
    ("min_relative_uncertainty", math.inf, "min_relative_uncertainty = inf"),  # else: every sigma inf
    ("noise_seeds", [1, 1], "noise_seeds = [1, 1]: 1 given twice"),  # else: no spread, a noise floor too low
    ("noise_seeds", [0, 1], "0 is the own seed of tiny_bin.toml"),  # else: the baseline run twice as one
    ("noise_seeds", [-1], "noise_seeds[0] = -1"),
    ("noise_seeds", [1.5], "noise_seeds[0] = 1.5: must be a whole number"),  # else: seed 1, silently
    ("noise_seeds", [2**63], "noise_seeds[0] = 9223372036854775808"),
    ("noise_seeds", 3, "noise_seeds = 3: must be a list of whole numbers"),  # else: TypeError
    ("noise_seeds", "12", "noise_seeds = '12': must be a list"),  # else: seeds 1 and 2
    ("signature_seeds", [5], "signature_seeds [5]: not among the noise seeds [1, 2, 3, 4]"),  # else: all skipped
    # else: a candidate that does nothing fits the seed noise its signature shares with the residual
    ("signature_seeds", [1, 2, 3, 4], "no noise seed is left for the residual"),
    ("noise_seeds", [], "noise_seeds = [], signature_seeds = []: no noise seed is left for the residual"),
    ("signature_seeds", [1, 1], "signature_seeds = [1, 1]: 1 given twice"),
    ("candidates", [], "candidates = []: none to trace"),  # else: a trace of nothing
    ("candidates", "soil_tool_friction", "must be a list of candidate names"),  # else: 'candidates ['s', 'o', ...]'
    ("candidates", ["nope"], "candidates ['nope']: unknown; known are"),  # else: refused after the baseline ran
    ("candidates", ["soil_tool_friction"] * 2, "candidates ['soil_tool_friction']: given twice"),
    ("candidates", [["soil_tool_friction"]], "unknown"),  # else: TypeError: unhashable type
    ("scene_set", "gpu", "scene set 'gpu': must be one of paper, cpu, smoke"),
    ("scene_set", ["cpu"], "scene set ['cpu']: must be one of"),  # else: TypeError: unhashable type
    ("calibrate_best", "no", "calibrate_best = 'no': must be True or False"),
    ("frame_stride", 0, "frame_stride = 0: must be a whole number of steps >= 1"),
    ("log", "print", "log = 'print': must be a function"),
]


@pytest.mark.parametrize("key, value, says", BAD_LOOP, ids=[f"{k}-{i}" for i, (k, _, _) in enumerate(BAD_LOOP)])
def test_a_bad_option_of_close_loop_is_refused_naming_key_and_range(nothing_runs, tmp_path, data_file, key, value,
                                                                     says):
    with pytest.raises(ConfigError) as info:
        loop_module.close_loop(data_file, **{"scene_set": "paper", "out_dir": tmp_path / "out", key: value})
    assert says in str(info.value), str(info.value)
    assert not (tmp_path / "out").exists()


def test_an_unknown_keyword_of_close_loop_is_a_type_error_before_anything_runs(nothing_runs, tmp_path, data_file):
    with pytest.raises(TypeError, match="frame_strid.*cache_dir, frame_stride, fresh"):
        loop_module.close_loop(data_file, scene_set="paper", out_dir=tmp_path / "out", frame_strid=5)


def test_an_output_folder_that_is_a_file_is_refused(nothing_runs, tmp_path, data_file):
    (tmp_path / "out").write_text("")
    with pytest.raises(ConfigError, match="out_dir = .*out': a file, not a folder"):
        loop_module.close_loop(data_file, scene_set="paper", out_dir=tmp_path / "out")
    with pytest.raises(ConfigError, match="cache_dir = .*a file, not a folder"):
        loop_module.close_loop(data_file, scene_set="paper", out_dir=tmp_path / "o2", cache_dir=tmp_path / "out")


def test_data_the_loop_cannot_fit_is_refused(nothing_runs, tmp_path):
    header_only = tmp_path / "empty.csv"
    header_only.write_text(",".join(COLUMNS) + "\n")
    with pytest.raises(ConfigError, match="empty.csv\\): no rows, nothing to fit"):  # else: IndexError
        loop_module.close_loop(header_only, scene_set="paper", out_dir=tmp_path / "out")
    trends = _csv(tmp_path / "t", kinds=("trend",) * len(CONDITIONS))
    with pytest.raises(ConfigError, match="every row is of kind trend"):
        loop_module.close_loop(trends, scene_set="paper", out_dir=tmp_path / "out")
    with pytest.raises(ConfigError, match="no rows, nothing to compare with"):
        validate_module.validate(load_measured(header_only), scene_set="paper", out_dir=tmp_path / "out")
    assert not (tmp_path / "out").exists()


# --------------------------------------------------------------------------------------------
# validate
# --------------------------------------------------------------------------------------------

BAD_VALIDATE = [
    ("seeds", [1, 1], "seeds = [1, 1]: 1 given twice"),  # else: one run averaged with itself
    ("seeds", [1.7], "seeds[0] = 1.7: must be a whole number"),  # else: seed 1
    ("seeds", [-1], "seeds[0] = -1: must be in [0, 9.22337e+18]"),
    ("seeds", ["3"], "seeds[0] = '3': must be a whole number"),  # else: seed 3 from a string
    ("seeds", 7, "seeds = 7: must be a list"),  # else: TypeError
    ("scene_set", "GPU", "scene set 'GPU': must be one of"),
    ("frame_stride", -5, "frame_stride = -5: must be a whole number of steps >= 1"),  # else: refused by the run
    ("frame_stride", 2.5, "frame_stride = 2.5"),
    ("fresh", "yes", "fresh = 'yes': must be True or False"),
    ("write_report", None, "write_report = None: must be True or False"),
    ("device", None, "device = None: must be a Warp device name"),  # else: the default device, a GPU where one is
]


@pytest.mark.parametrize("key, value, says", BAD_VALIDATE,
                         ids=[f"{k}-{i}" for i, (k, _, _) in enumerate(BAD_VALIDATE)])
def test_a_bad_option_of_validate_is_refused_before_anything_runs(nothing_runs, tmp_path, data_file, key, value,
                                                                   says):
    with pytest.raises(ConfigError) as info:
        validate_module.validate(load_measured(data_file), **{"scene_set": "paper", "out_dir": tmp_path / "out",
                                                                   key: value})
    assert says in str(info.value), str(info.value)
    assert not (tmp_path / "out").exists()


@hypothesis.settings(max_examples=40, **SETTINGS)
@hypothesis.given(seeds=SEEDS | ANY)
def test_validate_takes_exactly_the_seeds_it_allows(nothing_runs, monkeypatch, tmp_path, data_file, seeds):
    data = load_measured(data_file)

    def reached(*args, **kwargs):
        raise Reached
    monkeypatch.setattr(validate_module, "_run_condition", reached)
    ok = seeds is None or (_seeds_ok(seeds))
    with pytest.raises(Reached if ok else ConfigError) as info:
        validate_module.validate(data, scene_set="paper", out_dir=tmp_path / "out", seeds=seeds, write_report=False,
                                 log=lambda m: None)
    if not ok:
        assert "seeds" in str(info.value)


# --------------------------------------------------------------------------------------------
# the trace
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("key, value, says", [
    ("workers", 0, "workers = 0"),
    ("scene_set", "gpu", "scene set 'gpu'"),
    ("frame_stride", 0, "frame_stride = 0"),
    ("noise_seeds", [1, 1], "given twice"),
    ("candidates", ["nope"], "unknown"),
    ("signature_seeds", [5], "not among the noise seeds"),
    ("alpha", 0.0, "alpha = 0.0"),
    ("min_relative_uncertainty", math.nan, "min_relative_uncertainty"),
])
def test_a_bad_option_of_trace_is_refused_before_anything_runs(nothing_runs, tmp_path, data_file, key, value, says):
    with pytest.raises(ConfigError, match=None) as info:
        trace_module.trace(load_measured(data_file), **{"scene_set": "paper", "out_dir": tmp_path / "out",
                                                          "log": lambda m: None, key: value})
    assert says in str(info.value), str(info.value)
    assert not (tmp_path / "out").exists()


def test_check_trace_options_takes_the_defaults_and_refuses_bad_values():
    trace_module.check_trace_options()
    trace_module.check_trace_options(list(CANDIDATES), [3, 4], [4], 0.0, 0.999)
    trace_module.check_trace_options(noise_seeds=[7], signature_seeds=[])
    for kw in ({"candidates": ["nope"]}, {"noise_seeds": [1, 1]}, {"signature_seeds": [5]}, {"alpha": 1.0},
               {"min_relative_uncertainty": -1e-9}):
        with pytest.raises(ConfigError, match=next(iter(kw)).split("_")[0]):
            trace_module.check_trace_options(**kw)


# --------------------------------------------------------------------------------------------
# the command line
# --------------------------------------------------------------------------------------------

PAPER = ["--scene-set", "paper"]
"""The scene files' own values (tiny_bin.toml has no cpu preset)."""

CLI_LOOP = [
    (["--stages", "0"], "stages = 0"),
    (["--refine", "-2"], "refine = -2"),
    (["--holdout-every", "1"], "holdout_every = 1"),
    (["--design-points", "0"], "design_points = 0"),
    (["--alpha", "nan"], "alpha = nan: must be a number in (0, 1)"),
    (["--alpha", "1"], "alpha = 1.0: must be a number in (0, 1)"),
    (["--min-relative-uncertainty", "inf"], "min_relative_uncertainty = inf"),
    (["--noise-seeds", "1", "1"], "noise_seeds = [1, 1]: 1 given twice"),
    (["--noise-seeds", "0", "3"], "0 is the own seed of tiny_bin.toml"),
    (["--noise-seeds", "-4"], "noise_seeds[0] = -4"),
    (["--signature-seeds", "5"], "signature_seeds [5]: not among the noise seeds [1, 2, 3, 4]"),
    (["--noise-seeds", "3", "--signature-seeds", "3"], "no noise seed is left for the residual"),
    (["--candidates", "nope,soil_tool_friction"], "candidates ['nope']: unknown"),
    (["--candidates", ","], "candidates = []: none to trace"),  # else: a trace of no candidate
    (["--frame-stride", "0"], "frame_stride = 0"),
    (["--workers", "0"], "workers = 0"),
    (["--device", "tpu:7"], "device = 'tpu:7'"),
]


@pytest.mark.parametrize("args, says", CLI_LOOP, ids=[a[0] + str(i) for i, (a, _) in enumerate(CLI_LOOP)])
def test_the_loop_command_refuses_a_bad_option_in_one_line(nothing_runs, capsys, tmp_path, data_file, args, says):
    line = one_line_error(capsys, main(["loop", str(data_file), *PAPER, "--out", str(tmp_path / "out"), *args]))
    assert says in line, line
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("args, option", [(["--scene-set", "gpu"], "--scene-set"), (["--stages", "two"], "--stages"),
                                          (["--noise-seeds", "x"], "--noise-seeds"), (["--alpha", ""], "--alpha")])
def test_a_value_of_the_wrong_type_is_argparses_error(nothing_runs, capsys, tmp_path, data_file, args, option):
    with pytest.raises(SystemExit) as info:
        main(["loop", str(data_file), *PAPER, "--out", str(tmp_path / "out"), *args])
    assert info.value.code == 2 and f"argument {option}" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("args, says", [
    (["--seed", "1", "--seed", "1"], "seeds = [1, 1]: 1 given twice"),
    (["--seed", "-1"], "seeds[0] = -1"),
    (["--frame-stride", "-1"], "frame_stride = -1"),
])
def test_the_validate_command_refuses_a_bad_option_in_one_line(nothing_runs, capsys, tmp_path, data_file, args, says):
    line = one_line_error(capsys, main(["validate", str(data_file), *PAPER, "--out", str(tmp_path / "out"), *args]))
    assert says in line, line
    assert not (tmp_path / "out").exists()


def test_the_commands_refuse_data_without_rows(nothing_runs, capsys, tmp_path):
    empty = tmp_path / "empty.csv"
    empty.write_text(",".join(COLUMNS) + "\n")
    for command in ("validate", "loop"):
        line = one_line_error(capsys, main([command, str(empty), *PAPER, "--out", str(tmp_path / "out")]))
        assert "no rows" in line and "empty.csv" in line, line
    assert not (tmp_path / "out").exists()
