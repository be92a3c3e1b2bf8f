"""JKR cohesion and the hysteretic spring with linear cohesion against their closed forms."""
import math

import numpy as np
import pytest
import warp as wp
from helpers import soft_material

import warpdem as wd
from warpdem.kernels import contact_laws
from warpdem.materials import effective_youngs_modulus, jkr_separation_overlap

R = 0.002  # m
GAMMA = 0.5  # J/m^2


def _kinematic_pair(device, law, start_overlap, speed, steps, **params):
    """Sphere B moves along +x away from (speed > 0) or towards sphere A at constant speed;
    returns overlap and the normal force on B (positive = repulsive) at every step."""
    b = wd.ModelBuilder(gravity=(0, 0, 0))
    mat = soft_material(restitution=0.5, friction=0.5)
    b.add_material(mat)
    b.set_interaction("soil", "soil", wd.Interaction(restitution=0.5, static_friction=0.5, law=law, params=params))
    b.add_particle((0, 0, 0), R, "soil", fixed=True)
    b.add_particle((2 * R - start_overlap, 0, 0), R, "soil", velocity=(speed, 0, 0), fixed=True)
    model = b.finalize(device)
    state, solver = model.state(), wd.Solver(model)
    dt = 0.2 * model.rayleigh_time_step
    overlap, force = [], []
    for _ in range(steps):
        q = state.particle_q.numpy().copy()
        solver.step(state, dt)
        overlap.append(2 * R - (q[1, 0] - q[0, 0]))
        force.append(state.particle_f.numpy()[1, 0])
    return np.array(overlap), np.array(force), effective_youngs_modulus(mat, mat), dt


def jkr_curve(a, r_eff, e_eff, gamma):
    """EDEM's JKR relations, parametric in the contact radius a."""
    delta = a * a / r_eff - 2 * np.sqrt(np.pi * gamma * a / e_eff)
    force = 4 * e_eff * a**3 / (3 * r_eff) - 4 * np.sqrt(np.pi * gamma * e_eff) * a**1.5
    return delta, force


def test_jkr_unloading_curve_pull_off_and_separation(device):
    r_eff = R / 2
    ov, f, e_eff, dt = _kinematic_pair(device, "jkr", 2e-5, 0.02, 1, surface_energy=GAMMA)
    d_c = jkr_separation_overlap(r_eff, e_eff, GAMMA)
    steps = int((2e-5 - 1.3 * d_c) / (0.02 * dt)) + 2
    ov, f, _, _ = _kinematic_pair(device, "jkr", 2e-5, 0.02, steps, surface_energy=GAMMA)
    in_contact = f != 0.0
    # the contact holds into tension and lets go at d_c, within one step of travel
    last = ov[in_contact].min()
    assert last < 0.0
    assert last == pytest.approx(d_c, abs=0.02 * dt + 1e-3 * abs(d_c))
    assert np.all(f[ov < d_c - 0.02 * dt] == 0.0)
    # force-overlap curve: compare with the parametric closed form at each sampled overlap
    a = np.linspace(1e-7, 0.2 * R, 20000)
    d_ref, f_ref = jkr_curve(a, r_eff, e_eff, GAMMA)
    stable = a >= (np.pi * GAMMA * r_eff**2 / (4 * e_eff)) ** (1 / 3)  # branch right of d_c
    order = np.argsort(d_ref[stable])
    f_interp = np.interp(ov[in_contact], d_ref[stable][order], f_ref[stable][order])
    scale = 3 * np.pi * GAMMA * r_eff
    assert np.max(np.abs(f[in_contact] - f_interp)) < 0.01 * scale
    # largest tensile force: 3 pi gamma R*
    assert -f.min() == pytest.approx(scale, rel=0.01)


def test_jkr_contact_forms_on_touching_with_the_jkr_force(device):
    r_eff = R / 2
    ov, f, e_eff, dt = _kinematic_pair(device, "jkr", -2e-6, -0.02, 60, surface_energy=GAMMA)
    assert np.all(f[ov < 0] == 0.0)  # approaching: no force before touching
    first = np.argmax(ov > 0)
    a = np.linspace(1e-7, 0.2 * R, 200000)
    d_ref, f_ref = jkr_curve(a, r_eff, e_eff, GAMMA)
    stable = a >= (np.pi * GAMMA * r_eff**2 / (4 * e_eff)) ** (1 / 3)
    order = np.argsort(d_ref[stable])
    expected = np.interp(ov[first:], d_ref[stable][order], f_ref[stable][order])
    np.testing.assert_allclose(f[first:], expected, atol=0.01 * 3 * np.pi * GAMMA * r_eff)
    # at touching the force is already attractive: -8/3 pi gamma R*
    assert f[first] == pytest.approx(-8 / 3 * np.pi * GAMMA * r_eff, rel=0.05)


@wp.kernel
def _jkr_roots(overlap: wp.array(dtype=float), x_previous: wp.array(dtype=float), scales: wp.vec2,
               out: wp.array(dtype=wp.vec2)):
    i = wp.tid()
    out[i] = contact_laws.jkr_contact_radius(overlap[i], scales, x_previous[i])


def test_jkr_contact_radius_from_any_previous_point(device):
    """The solve started from the contact's last root (near or far, either side of the new root,
    or cold) lands on the root of d/|d_c| = (x^4 - 4x)/3 that numpy finds independently."""
    rng = np.random.default_rng(7)
    a_c, d_c = 1.0e-4, 2.0e-6
    n = 4000
    x_true = np.concatenate([1.0 + rng.uniform(0, 3, n // 2), 1.0 + rng.uniform(0, 1e-3, n // 2)])
    overlap = (x_true**4 - 4 * x_true) / 3 * d_c
    near = x_true * (1 + rng.normal(0, 1e-3, n))  # a step's change
    far = 1.0 + rng.uniform(0, 4, n)  # any other root
    x_previous = np.concatenate([near, far, np.zeros(n)])  # 0: a new contact
    overlap = np.tile(overlap, 3)
    out = wp.zeros(3 * n, dtype=wp.vec2, device=device)
    wp.launch(_jkr_roots, 3 * n, inputs=[wp.array(overlap, dtype=float, device=device),
                                         wp.array(x_previous, dtype=float, device=device),
                                         wp.vec2(a_c, d_c), out], device=device)
    a, x = out.numpy().T
    x_ref = np.array([max(r.real for r in np.roots([1, 0, 0, -4, -3 * t]) if abs(r.imag) < 1e-9)
                      for t in overlap / d_c])
    x64 = x.astype(np.float64)
    residual = np.abs((x64**4 - 4 * x64) / 3 - overlap / d_c)
    # the solve's own stopping rule, 1e-6 (|d|/|d_c| + 1), with float32's rounding of x^4
    assert np.all(residual < 2e-6 * (np.abs(overlap / d_c) + 1))
    assert np.all(x >= 1.0)  # the stable branch
    conditioned = np.abs(x_ref - 1) > 0.1  # near x = 1 (separation) d(x) is flat and x ill-posed
    np.testing.assert_allclose(x[conditioned], x_ref[conditioned], rtol=1e-5)
    np.testing.assert_allclose(a, a_c * x64**2, rtol=1e-6)


def test_hysteretic_spring_loading_with_linear_cohesion(device):
    k1, kc = 2000.0, 5.0e6
    ov, f, _, _ = _kinematic_pair(device, "hysteretic_spring", -1e-6, -0.01, 300, loading_stiffness=k1,
                                  cohesion_energy_density=kc)
    touching = ov > 0
    expected = k1 * ov[touching] - kc * np.pi * (R / 2) * ov[touching]
    np.testing.assert_allclose(f[touching], expected, rtol=1e-4, atol=1e-9)
    assert np.all(f[~touching] == 0)


@pytest.mark.parametrize("e", [0.3, 0.6])
def test_hysteretic_impact_dissipates_what_the_law_predicts(device, e):
    """Impact on a plane: loading slope k1, unloading slope k2 = k1/e^2 from the plastic
    overlap d0 = d_max (1 - e^2); dissipated energy 1/2 k1 d_max^2 (1 - e^2); rebound e v."""
    k1, v = 5000.0, 0.3
    b = wd.ModelBuilder(gravity=(0, 0, 0))
    b.add_material(soft_material(shear=1e7))
    b.set_interaction("soil", "soil", wd.Interaction(restitution=e, static_friction=0.5, law="hysteretic_spring",
                                                     params={"loading_stiffness": k1}))
    b.add_particle((0, 0, R + 1e-6), R, "soil", velocity=(0, 0, -v))
    b.add_plane((0, 0, 0), (0, 0, 1), "soil")
    model = b.finalize(device)
    state, solver = model.state(), wd.Solver(model, max_rayleigh_fraction=1.0)
    mass = model.particle_mass[0]
    dt = 0.002 * math.pi * math.sqrt(mass / k1)  # 1/500 of the loading half-period
    ov, f = [], []
    for _ in range(2000):
        z = state.particle_q.numpy()[0, 2]
        solver.step(state, dt)
        ov.append(R - z)
        f.append(state.particle_f.numpy()[0, 2])
    ov, f = np.array(ov), np.array(f)
    d_max = v * math.sqrt(mass / k1)
    assert ov.max() == pytest.approx(d_max, rel=0.01)
    assert state.particle_qd.numpy()[0, 2] == pytest.approx(e * v, rel=0.01)
    peak = np.argmax(ov)
    load, unload = slice(5, peak - 5), slice(peak + 5, None)
    on = f[unload] > 0
    assert np.polyfit(ov[load], f[load], 1)[0] == pytest.approx(k1, rel=0.01)
    assert np.polyfit(ov[unload][on], f[unload][on], 1)[0] == pytest.approx(k1 / e**2, rel=0.01)
    dissipated = 0.5 * mass * v**2 - 0.5 * mass * state.particle_qd.numpy()[0, 2] ** 2
    assert dissipated == pytest.approx(0.5 * k1 * d_max**2 * (1 - e**2), rel=0.02)


def test_bad_cohesion_parameters():
    b = wd.ModelBuilder()
    b.add_material(soft_material())
    with pytest.raises(wd.ConfigError, match=r"surface_energy = -1.0 J/m\^2: must be in \[0, inf\)"):
        b.set_interaction("soil", "soil", wd.Interaction(0.5, 0.5, law="jkr", params={"surface_energy": -1.0}))
    with pytest.raises(wd.ConfigError, match="needs surface_energy"):
        b.set_interaction("soil", "soil", wd.Interaction(0.5, 0.5, law="jkr"))
    with pytest.raises(wd.ConfigError, match="unknown parameter 'surface_energy' for law 'hertz_mindlin'"):
        b.set_interaction("soil", "soil", wd.Interaction(0.5, 0.5, params={"surface_energy": 1.0}))
    with pytest.raises(wd.ConfigError, match="loading_stiffness = 0"):
        b.set_interaction("soil", "soil", wd.Interaction(0.5, 0.5, law="hysteretic_spring",
                                                         params={"loading_stiffness": 0}))


def test_laws_compose_per_material_pair(device):
    """soil-soil JKR holds in tension while soil-steel Hertz-Mindlin lets go at touching: two
    kinematic soil spheres leave a soil sphere and a steel sphere at the same speed."""
    b = wd.ModelBuilder(gravity=(0, 0, 0))
    b.add_material(soft_material("soil"))
    b.add_material(soft_material("steel", shear=1e6))
    b.set_interaction("soil", "soil", wd.Interaction(0.5, 0.5, law="jkr", params={"surface_energy": GAMMA}))
    b.set_interaction("soil", "steel", wd.Interaction(0.5, 0.5))
    b.add_particle((0, 0, 0), R, "soil", fixed=True)
    b.add_particle((2 * R - 1e-5, 0, 0), R, "soil", fixed=True, velocity=(0.02, 0, 0))
    b.add_particle((0, 0.1, 0), R, "steel", fixed=True)
    b.add_particle((2 * R - 1e-5, 0.1, 0), R, "soil", fixed=True, velocity=(0.02, 0, 0))
    model = b.finalize(device)
    state, solver = model.state(), wd.Solver(model)
    dt = 0.2 * model.rayleigh_time_step
    tension = np.zeros(2)
    for _ in range(60):
        solver.step(state, dt)
        f = state.particle_f.numpy()
        tension = np.maximum(tension, [-f[1, 0], -f[3, 0]])
    assert tension[0] == pytest.approx(3 * np.pi * GAMMA * R / 2, rel=0.01)  # JKR pull-off, R* = R/2
    assert tension[1] == 0.0  # Hertz-Mindlin never pulls


@pytest.mark.parametrize("load, stays", [(0.5, True), (1.1, False)])
def test_jkr_holds_a_particle_on_a_wall_against_a_pull(device, load, stays):
    """A sphere stuck to a JKR plane, pulled away by a body force of ``load`` x the pull-off
    force 3 pi gamma R (R* = R for a wall): held below it, released above it."""
    b = wd.ModelBuilder(gravity=(0, 0, 0))
    mat = soft_material(restitution=0.3)
    b.add_material(mat)
    b.set_interaction("soil", "soil", wd.Interaction(0.3, 0.5, law="jkr", params={"surface_energy": GAMMA}))
    b.add_particle((0, 0, R - 1e-7), R, "soil")  # touching: the contact forms
    b.add_plane((0, 0, 0), (0, 0, 1), "soil")
    model = b.finalize(device)
    mass = model.particle_mass[0]
    pull = load * 3 * np.pi * GAMMA * R / mass
    b.gravity = np.array([0.0, 0.0, pull])
    model = b.finalize(device)
    state, solver = model.state(), wd.Solver(model)
    dt = 0.2 * model.rayleigh_time_step
    for _ in range(3000):
        solver.step(state, dt)
    lifted = state.particle_q.numpy()[0, 2] - R
    if stays:
        assert lifted < 0.05 * R
    else:
        assert lifted > R
