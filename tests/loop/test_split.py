"""Which conditions the calibration holds out (:func:`warpdem.loop.calibrate.split_conditions`):
those most inside the range of the others, whatever the order of the file, so that the
calibration sees every varied key's end values and the held-out error is of conditions between
those it saw; or those the user names (:func:`~warpdem.loop.calibrate.held_out_split`,
``--hold-out``)."""
from __future__ import annotations

import itertools
import shutil

import pytest
from undeclared import measured_csv

from warpdem.errors import ConfigError
from warpdem.loop.calibrate import held_out_split, split_conditions
from warpdem.validation import load_measured

GRID = [f"opener.shape.rake_angle_deg={a!r};opener.depth_m={d!r}" for d in (0.007, 0.013) for a in (30.0, 60.0, 90.0)]
"""Rake angle 30/60/90 deg at two depths: the undeclared-effect tests' conditions."""


def _held(folder, conditions, kinds=None, holdout_every=3) -> set[str]:
    data = load_measured(measured_csv(folder, conditions, kinds))
    train, test = split_conditions(data, holdout_every)
    assert sorted(train + test) == list(range(len(data.rows))) and not set(train) & set(test)
    return {";".join(data.rows[i].overrides) for i in test}


def _two_scenes(tmp_path):
    """tiny_bin.toml at 8, 10 and 12 mm, other_bin.toml (the same file) as it is."""
    first = measured_csv(tmp_path / "a", ["opener.depth_m=0.008", "opener.depth_m=0.01", "opener.depth_m=0.012"])
    second = measured_csv(tmp_path / "b", [""])
    shutil.copy(second.with_name("tiny_bin.toml"), tmp_path / "a" / "other_bin.toml")
    lines = second.read_text().splitlines()
    lines[1] = lines[1].replace("tiny_bin.toml", "other_bin.toml")
    both = tmp_path / "a" / "both.csv"
    both.write_text(first.read_text() + "\n".join(lines[1:]) + "\n")
    return load_measured(both)


def test_the_middle_rake_angle_is_held_out_at_both_depths_in_any_order(tmp_path):
    """Six conditions, one in three held out: the two at 60 deg, between 30 and 90 deg, which the
    calibration keeps; the same for every order of the rows."""
    want = {c for c in GRID if "=60.0" in c}
    for k, order in enumerate(itertools.islice(itertools.permutations(GRID), 0, 720, 97)):
        assert _held(tmp_path / str(k), list(order)) == want, order


def test_a_sweep_keeps_its_end_values_in_training(tmp_path):
    """Depths 6-15 mm, one in two held out: five of the eight inside, never 6 or 15 mm."""
    depths = [f"opener.depth_m={d / 1000!r}" for d in range(6, 16)]
    held = _held(tmp_path, depths[::-1], holdout_every=2)
    assert len(held) == 5
    assert depths[0] not in held and depths[-1] not in held


def test_the_only_condition_of_its_scene_is_trained_on(tmp_path):
    """A second scene file with one condition beside a sweep of three in the first, one in three
    held out: the sweep's middle; the second scene's one condition stays in training."""
    data = _two_scenes(tmp_path)
    train, test = split_conditions(data)
    assert [data.rows[i].scene_path.name for i in test] == ["tiny_bin.toml"]
    assert [data.rows[i].overrides for i in test] == [("opener.depth_m=0.01",)]


def test_a_row_that_needs_a_held_out_condition_is_held_out(tmp_path):
    """A trend over the depth, run at 8 and 12 mm, beside value rows at 6, 8, 12 and 14 mm, one in
    two held out: 8 and 12 mm, inside 6-14 mm, and with them the trend."""
    depths = ["opener.depth_m=0.006", "opener.depth_m=0.008", "opener.depth_m=0.012", "opener.depth_m=0.014"]
    data = load_measured(measured_csv(tmp_path, [*depths, "opener.depth_m=0.01"], ["value"] * 4 + ["trend"]))
    train, test = split_conditions(data, 2)
    assert train == [0, 3] and test == [1, 2, 4]


def test_too_few_conditions_to_hold_one_out_is_refused(tmp_path):
    data = load_measured(measured_csv(tmp_path, GRID[:2]))
    with pytest.raises(ConfigError, match="holding out one in 3 leaves no held-out condition"):
        split_conditions(data)


def test_named_conditions_are_held_out_in_any_spelling(tmp_path):
    """A condition named by its scene file and overrides, or by its overrides alone where the
    data have one scene file; 10 mm written as 1e-2 m and with blanks is the same condition."""
    data = load_measured(measured_csv(tmp_path, GRID))
    want = [i for i, r in enumerate(data.rows) if r.overrides == ("opener.shape.rake_angle_deg=90.0",
                                                                   "opener.depth_m=0.013")]
    for spelled in ("tiny_bin.toml:opener.depth_m=0.013;opener.shape.rake_angle_deg=90.0",
                    "opener.depth_m = 1.3e-2; opener.shape.rake_angle_deg=90"):
        train, test = held_out_split(data, [spelled])
        assert test == want and train == [i for i in range(len(data.rows)) if i not in want]
    two = _two_scenes(tmp_path / "two")
    train, test = held_out_split(two, ["other_bin.toml:", "tiny_bin.toml:opener.depth_m=0.008"])
    assert sorted((two.rows[i].scene_path.name, two.rows[i].overrides) for i in test) == [
        ("other_bin.toml", ()), ("tiny_bin.toml", ("opener.depth_m=0.008",))]


@pytest.mark.parametrize("named, says", [
    (["opener.depth_m=0.02"], "'opener.depth_m=0.02': none of the data's conditions; they are 'tiny_bin.toml:"),
    (["other_bin.toml:opener.depth_m=0.013"], "other_bin.toml is not a scene file of the data"),
    ("opener.depth_m=0.013", "must be a list of one or more conditions"),
    ([], "must be a list of one or more conditions"),
    ([0.013], "held_out condition 0.013: must be a string"),
    (["opener.depth_m"], "opener.depth_m"),
    (GRID, "leaves no training row"),
])
def test_a_bad_named_condition_is_refused_naming_it(tmp_path, named, says):
    data = load_measured(measured_csv(tmp_path, GRID))
    with pytest.raises(ConfigError) as info:
        held_out_split(data, named)
    assert says in str(info.value), str(info.value)


def test_overrides_alone_are_refused_where_the_data_have_two_scene_files(tmp_path):
    with pytest.raises(ConfigError, match="the data have scene files other_bin.toml, tiny_bin.toml; name one as"):
        held_out_split(_two_scenes(tmp_path), ["opener.depth_m=0.008"])
