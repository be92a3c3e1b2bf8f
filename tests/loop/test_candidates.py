"""The candidate catalogue: every candidate's overrides are accepted by the scene schema of
every shipped soil-bin scene that can take it (no particles built), each names the pair by its
materials, not by its place in the file, and a user adds one in a few lines."""
from pathlib import Path

import pytest

from warpdem.errors import ConfigError
from warpdem.loop import CANDIDATES, Candidate, NotApplicable, interaction_index, register_candidate
from warpdem.params import Parameter
from warpdem.scenes import SCENES_DIR
from warpdem.scenes.config import apply_preset_and_overrides, read_scene_file, scene_spec

SCENES = sorted(p for p in SCENES_DIR.glob("*.toml")) + [Path(__file__).with_name("tiny_bin.toml")]


def _resolved(path):
    return apply_preset_and_overrides(read_scene_file(path), str(path), [])


@pytest.mark.parametrize("path", SCENES, ids=lambda p: p.stem)
def test_every_candidate_switches_on_in_every_scene_that_can_take_it(path):
    table = _resolved(path)
    taken = 0
    for cand in CANDIDATES.values():
        for name in cand.names:
            for level in cand.signature_levels(name):
                try:
                    over = cand.scene_overrides(table, {**cand.baseline_values(table), name: level})
                except NotApplicable:
                    continue
                taken += 1
                spec = scene_spec(apply_preset_and_overrides(read_scene_file(path), str(path), over), str(path))
                assert spec.name
    assert taken >= 4  # the soil-soil and soil-tool candidates at least


def test_the_pair_is_found_by_its_materials_not_its_place():
    table = _resolved(Path(__file__).with_name("tiny_bin.toml"))
    assert interaction_index(table, "soil", "soil") == 0
    assert interaction_index(table, "soil", "tool") == 2  # the opener's own material, not the walls' steel
    assert interaction_index(table, "wall", "soil") == 1
    over = CANDIDATES["soil_tool_friction"].scene_overrides(table, {"static_friction": 0.8})
    assert over == ["interactions.2.static_friction=0.8"]
    assert CANDIDATES["soil_tool_friction"].baseline_values(table) == {"static_friction": 0.3}
    jkr = CANDIDATES["jkr_cohesion"].scene_overrides(table, {"surface_energy": 2.0})
    assert jkr == ['interactions.0.law="jkr"', "interactions.0.surface_energy_J_per_m2=2.0"]
    with pytest.raises(NotApplicable, match="at least two layers"):
        CANDIDATES["subsoil_density"].scene_overrides(table, {"density_factor": 1.5})
    with pytest.raises(NotApplicable, match="no interaction"):
        interaction_index(table, "soil", "glass")


def test_a_value_outside_the_physical_range_is_refused():
    table = _resolved(Path(__file__).with_name("tiny_bin.toml"))
    with pytest.raises(ConfigError, match="rolling_friction"):
        CANDIDATES["rolling_resistance"].scene_overrides(table, {"rolling_friction": 2.0})


def test_a_user_adds_a_candidate_in_a_few_lines(monkeypatch):
    monkeypatch.setattr("warpdem.loop.candidates.CANDIDATES", dict(CANDIDATES))
    from warpdem.loop import candidates as mod

    c = register_candidate(Candidate(
        name="wall_friction", represents="friction of the soil on the bin's walls",
        parameters={"mu": Parameter("-", low=0.0, high=1.2, default=0.5)}, levels={"mu": (0.9,)},
        overrides=lambda t, p: [f"interactions.{interaction_index(t, 'soil', 'wall')}.static_friction={p['mu']!r}"]))
    assert mod.CANDIDATES["wall_friction"] is c
    table = _resolved(Path(__file__).with_name("tiny_bin.toml"))
    assert c.scene_overrides(table, {"mu": 0.9}) == ["interactions.1.static_friction=0.9"]
    assert c.baseline_values(table) == {"mu": 0.5} and c.describe()["parameters"]["mu"]["levels"] == [0.9]
    with pytest.raises(ConfigError, match="already registered"):
        register_candidate(c)
    with pytest.raises(ConfigError, match="finite range"):
        Candidate(name="x", represents="", parameters={"a": Parameter("-", low=0.0)}, overrides=lambda t, p: [])


def test_bonds_and_dual_spheres_switch_on_from_the_scenes_grains():
    table = _resolved(Path(__file__).with_name("tiny_bin.toml"))
    bonds = CANDIDATES["bond_strength"]
    assert bonds.baseline_values(table) == {"bond_strength": 0.0}
    over = dict(o.split("=", 1) for o in bonds.scene_overrides(table, {"bond_strength": 4e4}))
    young = 2 * 1.0e6 * (1 + 0.38)  # the soil's G and nu
    assert over["bonding.enabled"] == "true" and float(over["bonding.bond_radius_m"]) == pytest.approx(0.00125)
    assert float(over["bonding.normal_stiffness_N_per_m3"]) == pytest.approx(young / (5 * 0.0055))
    assert float(over["bonding.critical_shear_stress_Pa"]) == pytest.approx(2e4)
    assert bonds.scene_overrides(table, {"bond_strength": 0.0}) == ["bonding.enabled=false"]
    shape = CANDIDATES["particle_shape"]
    assert shape.baseline_values(table) == {"center_distance_ratio": 0.0}
    assert shape.scene_overrides(table, {"center_distance_ratio": 0.4}) == [
        'layers.0.shape.template="dual_sphere"', "layers.0.shape.center_distance_ratio=0.4"]
    seed000 = _resolved(SCENES_DIR / "core_ploughshare_seed000.toml")  # bonded per pair, dual spheres above only
    for name in ("bond_strength", "particle_shape"):
        with pytest.raises(NotApplicable):
            CANDIDATES[name].baseline_values(seed000)


def _two_layer_table(own_material: bool):
    """The tiny bin in two layers, the top 10 mm and the 10 mm below (of its own material
    ``subsoil`` or of the soil's)."""
    import copy

    table = _resolved(Path(__file__).with_name("tiny_bin.toml"))
    table = copy.deepcopy(table)
    top = {**table["layers"][0], "depth_range_m": [0.0, 0.01]}
    layer = {**top, "name": "subsoil", "tag": 2, "depth_range_m": [0.01, 0.02]}
    if own_material:
        table["materials"]["subsoil"] = dict(table["materials"]["soil"])
        layer["material"] = "subsoil"
    table["layers"] = [top, layer]
    return table


def test_depth_dependent_density_and_stiffness_scale_the_bottom_layers_own_material():
    table = _two_layer_table(own_material=True)
    mat = table["materials"]["subsoil"]
    key = "shear_modulus_Pa" if mat.get("shear_modulus_Pa") is not None else "youngs_modulus_Pa"
    assert CANDIDATES["subsoil_density"].scene_overrides(table, {"density_factor": 1.5}) == [
        f"materials.subsoil.density_kg_per_m3={1.5 * mat['density_kg_per_m3']!r}"]
    assert CANDIDATES["subsoil_stiffness"].scene_overrides(table, {"stiffness_factor": 2.0}) == [
        f"materials.subsoil.{key}={2.0 * mat[key]!r}"]
    assert CANDIDATES["subsoil_stiffness"].baseline_values(table) == {"stiffness_factor": 1.0}
    assert CANDIDATES["subsoil_density"].scene_overrides(table, {"density_factor": 1.0}) == []


def _applied(table, overrides):
    return apply_preset_and_overrides(table, "the two-layer tiny bin", overrides)


def _pairs(table):
    """(sorted material pair) -> the interaction row's other keys."""
    return {tuple(sorted(it["materials"])): {k: v for k, v in it.items() if k != "materials"}
            for it in table["interactions"]}


def test_a_layer_sharing_its_material_gets_a_copy_of_its_own_with_every_contact_of_the_soil():
    table = _two_layer_table(own_material=False)
    over = CANDIDATES["subsoil_density"].scene_overrides(table, {"density_factor": 1.5})
    got = _applied(table, over)
    copy_name = got["layers"][1]["material"]
    assert copy_name not in table["materials"] and got["layers"][0].get("material", "soil") == "soil"
    soil = table["materials"]["soil"]
    assert got["materials"][copy_name] == {**soil, "density_kg_per_m3": 1.5 * soil["density_kg_per_m3"]}
    pairs, before = _pairs(got), _pairs(table)
    # the copy touches the soil, itself, the walls and the tool as the soil does
    for other in ("soil", copy_name, "steel", "tool"):
        src = "soil" if other == copy_name else other
        assert pairs[tuple(sorted((copy_name, other)))] == before[tuple(sorted(("soil", src)))]
    assert len(pairs) == len(got["interactions"]) == len(before) + 4
    path = Path(__file__).with_name("tiny_bin.toml")
    layered = {**read_scene_file(path), "layers": table["layers"]}
    spec = scene_spec(apply_preset_and_overrides(layered, str(path), over), str(path))  # the schema takes it
    assert spec.name


def test_depth_dependent_density_grows_linearly_with_the_layers_mid_depth():
    table = _two_layer_table(own_material=False)
    table["layers"] = [table["layers"][0], {**table["layers"][1], "name": "middle"},
                       {**table["layers"][1], "name": "deep", "tag": 3, "depth_range_m": [0.02, 0.04]}]
    got = _applied(table, CANDIDATES["subsoil_density"].scene_overrides(table, {"density_factor": 2.0}))
    rho = table["materials"]["soil"]["density_kg_per_m3"]
    mids = (0.005, 0.015, 0.03)
    for lay, mid in zip(got["layers"], mids):
        want = rho * (1.0 + (mid - mids[0]) / (mids[-1] - mids[0]))
        assert got["materials"][lay.get("material", "soil")]["density_kg_per_m3"] == pytest.approx(want)
    # the two copies touch each other as the soil touches itself
    a, b = (lay["material"] for lay in got["layers"][1:])
    assert _pairs(got)[tuple(sorted((a, b)))] == _pairs(table)[("soil", "soil")]


def test_a_soil_effect_reaches_every_layer_material_in_either_order_of_combination():
    from warpdem.loop.candidates import combined, soil_pair_indices

    table = _two_layer_table(own_material=False)
    values = {"soil_friction.static_friction": 0.9, "subsoil_density.density_factor": 1.5}
    first = combined(CANDIDATES["soil_friction"], CANDIDATES["subsoil_density"])
    second = combined(CANDIDATES["subsoil_density"], CANDIDATES["soil_friction"])
    one = _applied(table, first.scene_overrides(table, values))
    other = _applied(table, second.scene_overrides(table, {k: values[k] for k in second.names}))
    assert _pairs(one) == _pairs(other) and one["materials"] == other["materials"]
    soils = {"soil", one["layers"][1]["material"]}
    for pair, keys in _pairs(one).items():
        if set(pair) <= soils:
            assert keys["static_friction"] == 0.9
    assert len(soil_pair_indices(one, "soil")) == 3 and len(soil_pair_indices(one, "tool")) == 2


def test_candidates_combined_switch_on_together_under_their_own_names():
    from warpdem.loop.candidates import combined

    table = _resolved(Path(__file__).with_name("tiny_bin.toml"))
    both = combined(CANDIDATES["soil_tool_friction"], CANDIDATES["jkr_cohesion"])
    assert both.name == "soil_tool_friction + jkr_cohesion"
    assert both.names == ["soil_tool_friction.static_friction", "jkr_cohesion.surface_energy"]
    assert both.bounds() == [(0.0, 1.2), (0.0, 20.0)]
    assert both.baseline_values(table) == {"soil_tool_friction.static_friction": 0.3,
                                           "jkr_cohesion.surface_energy": 0.0}
    over = both.scene_overrides(table, {"soil_tool_friction.static_friction": 0.75,
                                        "jkr_cohesion.surface_energy": 3.0})
    assert over == ["interactions.2.static_friction=0.75", 'interactions.0.law="jkr"',
                    "interactions.0.surface_energy_J_per_m2=3.0"]
    with pytest.raises(ConfigError, match="jkr_cohesion.surface_energy"):
        both.scene_overrides(table, {"soil_tool_friction.static_friction": 0.75, "jkr_cohesion.surface_energy": -1.0})
    with pytest.raises(ConfigError, match="at least two"):
        combined(CANDIDATES["soil_tool_friction"])
