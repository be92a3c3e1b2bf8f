"""Bad scene input ends in one clear ``warpdem: error:`` line (exit 2), never a traceback."""
from __future__ import annotations

from pathlib import Path

import pytest
from helpers import one_line_error

from warpdem import cli

SCENES = Path(__file__).resolve().parents[2] / "scenes"

BAD_FILES = {
    "binary": b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe",
    "latin1": 'name = "caf\xe9"\n'.encode("latin-1"),
    "nested-arrays": b"a = " + b"[" * 10_000 + b"]" * 10_000 + b"\n",
    "nested-inline-tables": b"a = " + b"{b = " * 2_000 + b"1" + b"}" * 2_000 + b"\n",
    "nested-dotted-keys": b"a." + b".".join([b"b"] * 10_000) + b" = 1\n",
    "nested-table-header": b"[" + b".".join([b"b"] * 10_000) + b"]\nc = 1\n",
}


@pytest.mark.parametrize("kind", list(BAD_FILES))
def test_bad_scene_file_is_one_error_naming_the_file(capsys, tmp_path, kind):
    scene = tmp_path / f"{kind}.toml"
    scene.write_bytes(BAD_FILES[kind])
    line = one_line_error(capsys, cli.main(["run", str(scene), "--out", str(tmp_path / "o")]))
    assert str(scene) in line


def test_deeply_nested_override_is_one_error(capsys, tmp_path):
    scene = tmp_path / "s.toml"
    scene.write_text('name = "s"\n')
    value = "[" * 5_000 + "]" * 5_000
    line = one_line_error(capsys, cli.main(["run", str(scene), "--set", f"x={value}", "--out", str(tmp_path / "o")]))
    assert "'x'" in line and "nest" in line


def _config_error(scene: str, overrides: list[str]) -> str:
    from warpdem.errors import ConfigError
    from warpdem.scenes.experiment import load_scene

    with pytest.raises(ConfigError) as info:
        load_scene(SCENES / scene, overrides)
    return str(info.value)


def test_a_long_record_interval_is_blamed_on_itself():
    msg = _config_error("demo_hoe.toml", ["preset=smoke", "run.record_interval_s=0.02"])
    assert "run.record_interval_s = 0.02" in msg and "bin.length_m" not in msg.split(":")[1]


def test_an_opener_wider_than_the_bin_says_so():
    msg = _config_error("demo_hoe.toml", ["opener.shape.width_m=0.5"])
    assert "opener.shape" in msg and "wider than the bin" in msg and "[0.19, -0.19]" not in msg


@pytest.mark.parametrize(("key", "value", "bound"), [("static_friction", 2.5, "[0, 2]"),
                                                     ("rolling_friction", 1.5, "[0, 1]")])
def test_friction_coefficients_have_a_physical_upper_bound(key, value, bound):
    msg = _config_error("demo_hoe.toml", [f"interactions.0.{key}={value}"])
    assert f"interactions.0.{key} = {value}" in msg and bound in msg


def _sized(d_min: float, d_max: float) -> list[str]:
    return [f"layers.{i}.size.{k}={v!r}" for i in (0, 1) for k, v in (("min_diameter_m", d_min),
                                                                         ("max_diameter_m", d_max))]


def test_a_bed_far_beyond_memory_is_refused_before_inserting(capsys, tmp_path):
    args = ["run", str(SCENES / "demo_hoe.toml"), *[a for o in _sized(1e-5, 1.2e-5) for a in ("--set", o)],
            "--out", str(tmp_path / "o")]
    line = one_line_error(capsys, cli.main(args))
    assert "particles" in line and "GB" in line and "this machine has" in line


def test_the_estimate_matches_the_inserted_count():
    from warpdem.scenes.experiment import load_scene

    exp = load_scene(SCENES / "demo_hoe.toml")
    assert abs(exp.estimated_particles() / exp.soil_bin.generate("cpu", settle=False).count - 1.0) < 0.05


def test_a_bed_beyond_the_card_is_refused(monkeypatch):
    from warpdem.errors import ConfigError
    from warpdem.scenes import experiment
    from warpdem.scenes.experiment import load_scene

    exp = load_scene(SCENES / "demo_hoe.toml", _sized(5e-4, 6e-4))  # about 1e7 particles, 3 GB
    monkeypatch.setattr(experiment, "host_memory_bytes", lambda: 10**12)
    monkeypatch.setattr(experiment, "device_memory_bytes", lambda device: 10**9)
    with pytest.raises(ConfigError, match=r"on cuda:0 \(300 B each\); it has 1 GB"):
        exp.check_resources("cuda:0")
    monkeypatch.setattr(experiment, "device_memory_bytes", lambda device: 10**11)
    assert exp.check_resources("cuda:0") > 10**7


def test_a_long_cpu_run_is_announced_with_its_estimate():
    from warpdem.scenes.experiment import load_scene

    logged: list[str] = []
    exp = load_scene(SCENES / "demo_hoe.toml", _sized(5e-4, 6e-4))
    exp.check_resources("cpu", logged.append)
    assert len(logged) == 1 and "warning" in logged[0] and " h on the CPU" in logged[0]
    logged.clear()
    load_scene(SCENES / "demo_hoe.toml").check_resources("cpu", logged.append)
    assert logged == []


# -- any mutation of a scene's values: a valid experiment or a ConfigError ----------------------

hypothesis = pytest.importorskip("hypothesis")
st = hypothesis.strategies

_SCALARS = st.one_of(st.booleans(), st.integers(-10**20, 10**20), st.floats(allow_nan=True, allow_infinity=True),
                     st.text(max_size=8))
_VALUES = st.recursive(_SCALARS, lambda inner: st.one_of(st.lists(inner, max_size=3),
                                                          st.dictionaries(st.text(max_size=6), inner, max_size=3)),
                       max_leaves=6)


def _scene_keys(name: str) -> tuple[dict, list[str]]:
    from warpdem.scenes.config import read_scene_file
    from warpdem.scenes.schema import flatten

    table = read_scene_file(SCENES / name)
    return table, [k for k, _ in flatten(table)]


@pytest.mark.parametrize("name", ["demo_hoe.toml", "tine_rows_seed001.toml"])
def test_any_mutated_value_gives_an_experiment_or_a_config_error(name):
    import copy

    from warpdem.errors import ConfigError
    from warpdem.scenes.experiment import load_scene_dict
    from warpdem.scenes.schema import set_dotted

    table, keys = _scene_keys(name)

    @hypothesis.settings(max_examples=40, deadline=None, derandomize=True, database=None)
    @hypothesis.given(st.lists(st.tuples(st.sampled_from(keys), _VALUES), min_size=1, max_size=3))
    def check(mutations):
        config = copy.deepcopy(table)
        try:
            for key, value in mutations:
                set_dotted(config, key, value)
            load_scene_dict(config, name)
        except ConfigError:
            pass

    check()


@pytest.mark.parametrize("override", ["opener.shape.height_m=1.8e-233", "opener.shape.height_m=6.9e16"])
def test_opener_dimensions_that_fold_its_mesh_are_a_config_error(override):
    assert "opener.shape" in _config_error("demo_hoe.toml", [override])


def test_any_override_text_gives_an_experiment_or_a_config_error():
    from warpdem.errors import ConfigError
    from warpdem.scenes.experiment import load_scene

    _, keys = _scene_keys("demo_hoe.toml")

    @hypothesis.settings(max_examples=60, deadline=None, derandomize=True, database=None)
    @hypothesis.given(st.sampled_from([*keys, "preset", "layers.5.name", "openers.0.name", "bin", "x.y"]),
                      st.text(max_size=12))
    def check(key, raw):
        try:
            load_scene(SCENES / "demo_hoe.toml", [f"{key}={raw}"])
        except ConfigError:
            pass

    check()
