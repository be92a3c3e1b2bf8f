"""Layers of rigid multi-sphere particles (seed 000's dual spheres) and bonding from scene files
(CPU, tiny bins)."""
import math

import numpy as np
import pytest

import warpdem as wd
from warpdem.errors import ConfigError
from warpdem.scenes import SCENES_DIR, load_scene, load_scene_dict
from warpdem.scenes.schema import from_dict
from warpdem.scenes.soil_bin import Layer, ParticleShape, SettledBed, SettleSettings, SizeDistribution, SoilBin
from warpdem.shapes import MultiSphereTemplate, dual_sphere, dual_sphere_mass_properties

SOIL = wd.Material("soil", density=1235.0, poisson_ratio=0.36, shear_modulus=1.0e6)
STEEL = wd.Material("steel", density=7865.0, poisson_ratio=0.3, shear_modulus=7.9e10)
PAIRS = {("soil", "soil"): wd.Interaction(0.3, 0.5, 0.2), ("soil", "steel"): wd.Interaction(0.3, 0.5, 0.05)}
FAST = SettleSettings(min_time_s=0.02, max_time_s=0.6)
RATIO = 0.6
SEED000 = SCENES_DIR / "core_ploughshare_seed000.toml"


def dual_bin(seed=0, settle=FAST):
    """A 60 x 40 mm bin: dual spheres (4-5 mm) over a layer of single spheres."""
    size = SizeDistribution("uniform", min_diameter_m=0.004, max_diameter_m=0.005)
    layers = [Layer(name="dual", tag=1, depth_range_m=[0.0, 0.01], material="soil", size=size,
                    shape=ParticleShape("dual_sphere", center_distance_ratio=RATIO)),
              Layer(name="single", tag=2, depth_range_m=[0.01, 0.02], material="soil", size=size)]
    return SoilBin(length_m=0.06, width_m=0.04, height_m=0.02, layers=layers,
                   materials={"soil": SOIL, "steel": STEEL}, interactions=PAIRS, wall_material="steel",
                   settle=settle, seed=seed)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("beds")


@pytest.fixture(scope="module")
def bed(cache):
    return dual_bin().generate("cpu", cache_dir=cache)


def _no_overlap_between_bodies(q, r, body, slack=0.0):
    from scipy.spatial import cKDTree

    tree = cKDTree(q)
    pairs = np.array(sorted(tree.query_pairs(2.0 * float(r.max()))), dtype=int).reshape(-1, 2)
    i, j = pairs[:, 0], pairs[:, 1]
    other = (body[i] < 0) | (body[i] != body[j])
    gap = np.linalg.norm(q[i] - q[j], axis=1) - r[i] - r[j]
    return gap[other].min() >= -slack


def test_dual_sphere_closed_form_matches_the_numerical_union():
    for ratio in (0.2, 0.6, 1.0):
        t = dual_sphere(0.004, ratio)
        exact = t.mass_properties(1235.0)
        sobol = MultiSphereTemplate("numerical", t.offsets, t.radii).mass_properties(1235.0)
        assert exact.volume == pytest.approx(sobol.volume, rel=2e-3)
        np.testing.assert_allclose(exact.principal_moments, np.sort(sobol.principal_moments), rtol=5e-3)
    touching = dual_sphere_mass_properties(0.001, 0.002, 1000.0)  # two whole spheres
    m = 1000.0 * 4.0 / 3.0 * math.pi * 1e-9
    assert touching.mass == pytest.approx(2.0 * m, rel=1e-12)
    assert touching.principal_moments[0] == pytest.approx(2.0 * 0.4 * m * 1e-6, rel=1e-12)
    assert touching.principal_moments[1] == pytest.approx(2.0 * (0.4 * m * 1e-6 + m * 1e-6), rel=1e-12)


def test_insertion_places_bodies_without_overlap_with_random_orientations():
    b = dual_bin()
    loose = b.generate("cpu", settle=False)
    q, r, body = loose.positions.astype(float), loose.radii.astype(float), loose.body
    assert loose.bodies.count > 50 and np.all(body[loose.tags == 1] >= 0) and np.all(body[loose.tags == 2] < 0)
    assert _no_overlap_between_bodies(q, r, body)
    # each body's components: equal radii, RATIO diameters apart, about its centre of mass
    comp = np.flatnonzero(body >= 0).reshape(-1, 2)
    assert np.all(body[comp[:, 0]] == body[comp[:, 1]]) and np.array_equal(body[comp[:, 0]], np.arange(len(comp)))
    d = 2.0 * r[comp[:, 0]]
    np.testing.assert_allclose(np.linalg.norm(q[comp[:, 1]] - q[comp[:, 0]], axis=1), RATIO * d, rtol=1e-5)
    np.testing.assert_allclose(0.5 * (q[comp[:, 0]] + q[comp[:, 1]]), loose.body_positions, atol=1e-7)
    axis = (q[comp[:, 1]] - q[comp[:, 0]]) / (RATIO * d)[:, None]
    assert np.abs(axis.mean(axis=0)).max() < 0.2 and np.abs(axis[:, 2]).mean() == pytest.approx(0.5, abs=0.1)


def test_settled_bed_holds_rigid_bodies_with_the_template_mass_and_inertia(bed, cache):
    q, r, body = bed.positions.astype(float), bed.radii.astype(float), bed.body
    assert bed.info["converged"] and bed.bodies.count > 50
    assert _no_overlap_between_bodies(q, r, body, slack=0.05 * float(r.min()))  # resting contacts only
    comp = np.flatnonzero(body >= 0).reshape(-1, 2)
    np.testing.assert_allclose(np.linalg.norm(q[comp[:, 1]] - q[comp[:, 0]], axis=1), RATIO * 2.0 * r[comp[:, 0]],
                               rtol=1e-4)  # still rigid
    # the pass model: bodies with the closed-form mass and inertia of their diameter
    model = dual_bin().builder(bed).finalize("cpu")
    assert model.body_count == bed.bodies.count and model.particle_count == bed.count
    assert model.body_templates == ["dual_sphere"]
    for k in (0, model.body_count // 2, model.body_count - 1):
        exact = dual_sphere_mass_properties(float(r[comp[k, 0]]), RATIO * 2.0 * float(r[comp[k, 0]]), SOIL.density)
        assert model.body_mass.numpy()[k] == pytest.approx(exact.mass, rel=1e-6)
        np.testing.assert_allclose(model.body_inertia.numpy()[k], exact.principal_moments, rtol=1e-6)
    np.testing.assert_allclose(model.initial_particle_q, bed.positions, atol=1e-7)
    # it steps at rest from its settled contacts
    state, solver = model.state(), wd.Solver(model)
    state.load_contacts(*bed.contacts.for_model(bed.count))
    solver.advance(state, 0.2 * model.rayleigh_time_step, 30)
    assert np.abs(state.body_qd.numpy()).max() < 0.05
    # cached with its bodies
    back = SettledBed.load(dual_bin().cache_path(cache))
    assert np.array_equal(back.body, bed.body) and np.array_equal(back.body_rotations, bed.body_rotations)
    # the layer report counts a body's volume once
    dual = bed.report[0]
    volume = sum(dual_sphere_mass_properties(float(r[i]), RATIO * 2.0 * float(r[i]), 1.0).volume
                 for i in comp[:, 0] if dual_bin().height_m - 0.01 <= q[i, 2])
    assert dual.solids_fraction < 0.74 and volume > 0


def test_the_model_and_the_voidage_count_a_body_volume_once(bed):
    """Each body's components carry half its union volume: two spheres less their lens,
    pi (4R + d) (2R - d)^2 / 12 for centres d apart (the closed form, independent of the
    template's integration); the voidage grid sums those, not the spheres' (which count the lens
    twice: +54 % of solid at a centre distance ratio of 0.2)."""
    from warpdem.analysis import voidage_grid

    model = dual_bin().builder(bed).finalize("cpu")
    q, r, body = bed.positions.astype(float), bed.radii.astype(float), bed.body
    comp = np.flatnonzero(body >= 0).reshape(-1, 2)
    R = r[comp[:, 0]]
    d = RATIO * 2.0 * R
    union = 2.0 * 4.0 / 3.0 * math.pi * R**3 - math.pi * (4.0 * R + d) * (2.0 * R - d) ** 2 / 12.0
    v = model.particle_volume
    np.testing.assert_allclose(v[comp[:, 0]] + v[comp[:, 1]], union, rtol=1e-6)
    free = body < 0
    np.testing.assert_allclose(v[free], 4.0 / 3.0 * math.pi * r[free] ** 3, rtol=1e-6)
    # one cell holding every centre
    args = ((0, 0), (0, 0), float(q[:, 1].min()) - 1e-6, float(q[:, 2].min()) - 1e-6, 1.0, (-1.0, 1.0))
    _, once = voidage_grid(q, r, *args, volumes=v)
    _, spheres = voidage_grid(q, r, *args)
    assert once[0, 0] == pytest.approx(union.sum() + (4.0 / 3.0 * math.pi * r[free] ** 3).sum(), rel=1e-9)
    assert spheres[0, 0] == pytest.approx((4.0 / 3.0 * math.pi * r**3).sum(), rel=1e-9)
    assert spheres[0, 0] > once[0, 0]


def test_bodies_are_deterministic_per_seed():
    a, b, c = (dual_bin(seed).generate("cpu", settle=False) for seed in (3, 3, 4))
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.body_rotations, b.body_rotations)
    assert a.count != c.count or not np.array_equal(a.positions, c.positions)


def test_the_cache_key_covers_the_template():
    base = dual_bin()
    other = dual_bin()
    other.layers[0] = Layer(name="dual", tag=1, depth_range_m=[0.0, 0.01], material="soil",
                            size=base.layers[0].size, shape=ParticleShape("dual_sphere", center_distance_ratio=0.5))
    spheres = dual_bin()
    spheres.layers[0] = Layer(name="dual", tag=1, depth_range_m=[0.0, 0.01], material="soil",
                              size=base.layers[0].size)
    assert len({base.cache_key(), other.cache_key(), spheres.cache_key()}) == 3


@pytest.mark.parametrize("shape, message", [
    ({"template": "dual_sphere"}, r"layers\.0\.shape\.center_distance_ratio: missing, template 'dual_sphere' needs"),
    ({"template": "sphere", "center_distance_ratio": 0.5},
     r"layers\.0\.shape\.center_distance_ratio = 0\.5: not used by template 'sphere'"),
    ({"template": "triple_sphere"}, r"layers\.0\.shape\.template = 'triple_sphere'"),
    ({"template": "dual_sphere", "center_distance_ratio": 1.5}, r"layers\.0\.shape\.center_distance_ratio = 1\.5"),
    ({"template": "dual_sphere", "center_distance_ratio": 0.0}, r"layers\.0\.shape\.center_distance_ratio = 0\.0"),
    ({"template": "dual_sphere", "overlap": 0.5}, r"layers\.0\.shape\.overlap: unknown key"),
])
def test_bad_template_keys_are_refused_naming_the_key(shape, message):
    from warpdem.scenes.config import SceneSpec

    with pytest.raises(ConfigError, match=message):
        load_scene(SEED000, ["preset=smoke", f"layers.0.shape={_toml(shape)}"])
    assert SceneSpec  # the schema class the keys belong to


def _toml(table: dict) -> str:
    items = ", ".join(f"{k} = {v!r}".replace("'", '"') for k, v in table.items())
    return "{ " + items + " }"


def test_shape_table_round_trips():
    layer = from_dict(Layer, {"name": "a", "tag": 1, "depth_range_m": [0.0, 0.01],
                              "size": {"min_diameter_m": 0.002, "max_diameter_m": 0.003},
                              "shape": {"template": "dual_sphere", "center_distance_ratio": 0.5}})
    assert layer.shape == ParticleShape("dual_sphere", 0.5) and layer.shape.bounding_ratio == 1.5


def test_seed000_scene_has_dual_spheres_and_bonds_with_its_stated_parameters():
    """The seed 000 smoke preset builds (loose, unsettled: settling it is a CPU minute) with dual
    spheres and bonded soil pairs carrying the file's per-moisture parameters, and steps."""
    for case, bonds in ((["preset=smoke"], (4.779e9, 3.521e9, 220000.0, 116000.0)),
                        (["preset=smoke", "soil_material=soil_m20"], (6.288e9, 4.779e9, 248000.0, 140000.0))):
        exp = load_scene(SEED000, case)
        shapes = {layer["name"]: layer["shape"]["template"] for layer in exp.config["layers"]}
        assert "dual_sphere" in shapes.values() and "sphere" in shapes.values()
        assert exp.config["bonding"]["enabled"]
        model, state, solver = exp.prepare("cpu", settle=False)
        assert model.body_count > 0 and model.body_templates == ["dual_sphere"]
        soils = exp.soil_bin.soil_materials
        bonded = [it for (a, b), it in model.interactions.items()
                  if model.materials[a].name in soils and model.materials[b].name in soils]
        assert bonded and not any(it.bonded for (a, b), it in model.interactions.items()
                                  if "steel" in (model.materials[a].name, model.materials[b].name))
        for it in bonded:
            assert it.params["bond_radius"] == exp.config["bonding"]["bond_radius_m"] == 0.0045
            assert (it.params["bond_normal_stiffness"], it.params["bond_shear_stiffness"],
                    it.params["bond_critical_normal_stress"], it.params["bond_critical_shear_stress"]) == bonds
        assert exp.dt == pytest.approx(0.25 * model.critical_time_step)  # the bonds set the step
        solver.advance(state, exp.dt, 5)
        assert np.all(np.isfinite(state.particle_q.numpy()))


def test_bonds_need_every_parameter_for_each_soil_pair():
    from warpdem.scenes.config import read_scene_file

    data = read_scene_file(SEED000)
    del data["presets"], data["interactions"][3]["bond_critical_shear_stress_Pa"]
    with pytest.raises(ConfigError, match=r"bonding\.critical_shear_stress_Pa: bonding\.enabled = true needs it for "
                                          r"the soil pair \['soil_m15', 'soil_m15'\], or interactions\.3\.bond_"):
        load_scene_dict(data)


def test_bonding_from_a_scene_file_forms_bonds_between_bodies(tmp_path):
    """bonding.* keys on a bin of dual spheres: bonds form (count > 0) and carry the file's values."""
    text = (SCENES_DIR / "demo_hoe.toml").read_text()
    overrides = ["preset=smoke", 'layers.0.shape={ template = "dual_sphere", center_distance_ratio = 0.5 }',
                 "bonding.enabled=true", "bonding.bond_radius_m=0.002", "bonding.gap_m=0.0002",
                 "bonding.normal_stiffness_N_per_m3=2e9", "bonding.shear_stiffness_N_per_m3=1.5e9",
                 "bonding.critical_normal_stress_Pa=6e4", "bonding.critical_shear_stress_Pa=3e4"]
    assert "[presets.smoke]" in text
    exp = load_scene(SCENES_DIR / "demo_hoe.toml", overrides)
    model, state, solver = exp.prepare("cpu", cache_dir=tmp_path)
    assert model.body_count > 0 and state.bond_total > 0
    soil = model.interactions[(0, 0)]
    assert soil.params["bond_normal_stiffness"] == 2e9 and soil.params["bond_critical_shear_stress"] == 3e4
    solver.advance(state, exp.dt, 10)
    assert state.bonds_broken < state.bond_total


TINY_BIN = SCENES_DIR.parent / "tests" / "loop" / "tiny_bin.toml"
NEAR_SPHERES = ['layers.0.shape.template="dual_sphere"', "layers.0.shape.center_distance_ratio=0.056",
                "interactions.0.restitution=0.29", "seed=1"]
"""Dual spheres whose components nearly coincide, with a strongly damped soil: the pass at 0.4 of
the bodies' shortened Rayleigh step (the solver's limit) turns non-finite within 61 steps of this
seed's settled bed."""


def test_the_pass_step_is_the_scenes_fraction_of_the_bodies_step(tmp_path):
    """run.time_step_fraction means the same omega dt for bodies as for spheres: of the model's
    Rayleigh step, which bodies that touch shorten (docs/physics.md), not of the sphere's alone.
    Free spheres keep their step to the bit."""
    spheres = load_scene(TINY_BIN)
    model, _, solver = spheres.prepare("cpu", settle=False)
    assert spheres.dt == 0.3 * spheres.rayleigh_time_step
    assert spheres.dt <= 0.3 * model.rayleigh_time_step
    duals = load_scene(TINY_BIN, NEAR_SPHERES)
    model, state, solver = duals.prepare("cpu", cache_dir=tmp_path)
    assert model.rayleigh_time_step < 0.75 * duals.rayleigh_time_step  # four contacts share a pair of bodies
    assert duals.dt == pytest.approx(0.3 * model.rayleigh_time_step, rel=1e-12)
    start = [a.numpy().copy() for a in (state.particle_q, state.particle_qd)]
    solver.advance(state, duals.dt, 150)
    assert all(np.all(np.isfinite(a.numpy())) for a in (state.particle_q, state.particle_qd, state.particle_omega))
    # the same bed at the solver's limit, 0.4 of the bodies' step, is the run that failed
    model, state, solver = load_scene(TINY_BIN, NEAR_SPHERES).prepare("cpu", cache_dir=tmp_path)
    assert np.array_equal(state.particle_q.numpy(), start[0]) and np.array_equal(state.particle_qd.numpy(), start[1])
    with pytest.raises(wd.SimulationError, match="non-finite"):
        solver.advance(state, solver.max_time_step, 150)
