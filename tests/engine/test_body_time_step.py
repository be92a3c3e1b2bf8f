"""The time steps of rigid multi-sphere bodies: two bodies share up to one contact per pair of
their component spheres, and each contact moves the body's mass and turns it about its centre
of mass with the lever arm of its contact point. Two dual spheres crossed at their waists (the
soil of tine_rows_seed001 with dual-sphere layers) touch by four nearly parallel contacts."""
import math

import numpy as np
import pytest
from scipy.linalg import eigh
from scipy.spatial.transform import Rotation

import warpdem as wd
from warpdem.materials import effective_shear_modulus, effective_youngs_modulus, resting_contact_stiffness
from warpdem.model import rayleigh_time_step
from warpdem.shapes import MultiSphereTemplate, contact_inverse_masses, dual_sphere

R = 0.0075  # m, component radius (the smoke preset's 15 mm particles)
RHO = 2550.0  # kg/m^3
G, NU = 1.0e6, 0.38
BOND_RADIUS = 0.5 * R
GAP = 1.0e-5  # m between the bonded components' surfaces: no Hertz contact acts


def _soil(restitution=0.6, friction=0.6):
    return wd.Material("soil", density=RHO, poisson_ratio=NU, shear_modulus=G, restitution=restitution,
                       static_friction=friction)


def _crossed(ratio, gap):
    """Centres of mass and rotations of two dual spheres on the z axis, their axes along x and
    y: each component of one is ``gap`` (m) from each of the other's."""
    h = ratio * R
    z = math.sqrt((2.0 * R + gap) ** 2 - 2.0 * h * h)
    return np.array([(0.0, 0.0, 0.0), (0.0, 0.0, z)]), np.array([(0.0, 0.0, 0.0, 1.0),
                                                                 Rotation.from_euler("z", 90, degrees=True).as_quat()])


def _random_unit(n, rng):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.mark.parametrize("ratio", [0.2, 1.0])
def test_contact_inverse_masses_of_a_dual_sphere(ratio):
    """The normal force on a component at c = (h, 0, 0) turns the body about a transverse axis:
    1/m + h^2/I_t; the tangential one acts at the contact point (lever up to h + R): the returned
    bound against a brute-force search over random normals and tangents."""
    t = dual_sphere(2.0 * R, ratio)
    props = t.mass_properties(RHO)
    m, inv_i = props.mass, 1.0 / props.principal_moments
    normal, tangential = contact_inverse_masses(props, t.radii)
    assert normal == pytest.approx(1.0 / m + (ratio * R) ** 2 * inv_i[1], rel=1e-9)
    rng = np.random.default_rng(0)
    n = _random_unit(200_000, rng)
    tan = np.cross(n, _random_unit(len(n), rng))
    tan /= np.linalg.norm(tan, axis=1, keepdims=True)
    best = max(((np.cross(c + R * n, tan) ** 2) @ inv_i).max() for c in props.principal_offsets)
    assert 1.0 / m + best <= tangential * (1.0 + 1e-9)
    assert 1.0 / m + best == pytest.approx(tangential, rel=3e-3)
    one = MultiSphereTemplate("one", [(0.0, 0.0, 0.0)], [R])
    alone = one.mass_properties(RHO)
    assert contact_inverse_masses(alone, one.radii) == pytest.approx((1.0 / alone.mass, 3.5 / alone.mass),
                                                                     rel=1e-12)


def test_sphere_models_keep_their_time_steps_to_the_bit():
    """Free spheres share one contact a pair: the Rayleigh step of the smallest particle and the
    critical step 2/sqrt(max(S_n 2/m, S_t 2 (1/m + R^2/I), k_r 2/I)) of the smallest, exactly."""
    bond = dict(bond_radius=0.001, bond_normal_stiffness=2.0e10, bond_shear_stiffness=1.0e10,
                bond_critical_normal_stress=5.0e4, bond_critical_shear_stress=2.5e4)
    b = wd.ModelBuilder()
    mat = _soil()
    b.add_material(mat)
    b.set_interaction("soil", "soil", wd.Interaction(0.5, 0.5, params=bond))
    radii = np.array([0.002, 0.0017, 0.0025])
    b.add_particles(np.array([(0.0, 0.0, 0.01), (0.01, 0.0, 0.01), (0.02, 0.0, 0.01)]), radii, "soil")
    model = b.finalize("cpu")
    r = radii[1:2]
    mass = 4.0 / 3.0 * math.pi * r**3 * np.array([RHO])
    inv_m, inv_i = 1.0 / mass, 1.0 / (0.4 * mass * r**2)
    im, ii, it = float(inv_m.max()), float(inv_i.max()), float((inv_m + r**2 * inv_i).max())
    kn, kt, kr = resting_contact_stiffness(model.interactions[(0, 0)], effective_youngs_modulus(mat, mat),
                                           effective_shear_modulus(mat, mat), float(r[0]) * float(r[0]) /
                                           (float(r[0]) + float(r[0])))
    assert model.critical_time_step == 2.0 / math.sqrt(max(kn * (im + im), kt * (it + it), kr * (ii + ii)))
    assert model.rayleigh_time_step == rayleigh_time_step(r[0], RHO, G, NU)


def _bonded_pair(ratio, shear_stiffness, velocity):
    """Two crossed dual spheres joined by a bond between each pair of components (four), no
    gravity, moving with ``velocity`` (m/s and 1/R rad/s, per body and axis)."""
    b = wd.ModelBuilder(gravity=(0.0, 0.0, 0.0))
    b.add_material(_soil())
    b.set_interaction("soil", "soil", wd.Interaction(0.6, 0.6, params=dict(
        bond_radius=BOND_RADIUS, bond_normal_stiffness=1.0e9, bond_shear_stiffness=shear_stiffness,
        bond_critical_normal_stress=1e30, bond_critical_shear_stress=1e30)))
    q, rot = _crossed(ratio, GAP)
    b.add_bodies(dual_sphere(2.0 * R, ratio), q, "soil", rotations=rot, velocities=velocity[:, :3],
                 angular_velocities=velocity[:, 3:] / R)
    return b.finalize("cpu"), q, rot


def _linearised_omega(model, ratio, q, rot, shear_stiffness):
    """sqrt of the largest eigenvalue of K x = omega^2 M x for the two bodies' 12 degrees of
    freedom, each bond a normal spring S_n A, two shear springs S_t A at its contact point and
    moment springs S_t J (twist), S_n J/2 (bending): an independent linearisation."""
    props = dual_sphere(2.0 * R, ratio).mass_properties(RHO)
    area, polar = math.pi * BOND_RADIUS**2, 0.5 * math.pi * BOND_RADIUS**4
    frames = [Rotation.from_quat(r_) * Rotation.from_matrix(props.principal_axes) for r_ in rot]
    comps = [[x + f.apply(c) for c in props.principal_offsets] for x, f in zip(q, frames)]

    def skew(p):
        return np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])

    k = np.zeros((12, 12))
    for xa in comps[0]:
        for xb in comps[1]:
            n = (xa - xb) / np.linalg.norm(xa - xb)
            p = 0.5 * (xa + xb)  # the bond's contact point, halfway across the gap
            spring = 1.0e9 * area * np.outer(n, n) + shear_stiffness * area * (np.eye(3) - np.outer(n, n))
            moment = shear_stiffness * polar * np.outer(n, n) + 0.5e9 * polar * (np.eye(3) - np.outer(n, n))
            jv = np.hstack([np.eye(3), -skew(p - q[0]), -np.eye(3), skew(p - q[1])])
            jw = np.hstack([np.zeros((3, 3)), np.eye(3), np.zeros((3, 3)), -np.eye(3)])
            k += jv.T @ spring @ jv + jw.T @ moment @ jw
    m = np.zeros((12, 12))
    for i, f in enumerate(frames):
        m[6 * i:6 * i + 3, 6 * i:6 * i + 3] = props.mass * np.eye(3)
        axes = f.as_matrix()
        m[6 * i + 3:6 * i + 6, 6 * i + 3:6 * i + 6] = axes @ np.diag(props.principal_moments) @ axes.T
    return math.sqrt(eigh(k, m, eigvals_only=True).max()), props.mass


def _kinetic_energy_growth(model, dt, steps):
    """Largest kinetic energy of the bodies over the last quarter of ``steps`` / the initial
    one (inf if the run blows up)."""
    state, solver = model.state(), wd.Solver(model, max_rayleigh_fraction=1.0, max_critical_fraction=1.0)
    assert solver.form_bonds(state, gap=2.0 * GAP) == 4  # every pair of components

    def energy():
        v, w = state.body_qd.numpy().astype(float), state.body_omega.numpy().astype(float)
        return 0.5 * float(model.body_mass.numpy()[0]) * (v**2).sum() + 0.5 * (
            state.body_angular_momentum.numpy().astype(float) * w).sum()

    e0, late = energy(), []
    for k in range(steps):
        try:
            solver.step(state, dt)
        except wd.SimulationError:
            return math.inf
        if k >= 3 * steps // 4:
            late.append(energy())
    return max(late) / e0


def test_crossed_bonded_dual_spheres_are_stable_at_the_critical_step():
    """Four bonds between two crossed dual spheres (ratio 0.2, shear springs a tenth as stiff)
    are four springs in parallel: omega^2 = 4 S_n A (1/m_a + 1/m_b). The builder's critical step
    lies within 5 % below that and below the exact linearised one, and the bodies, set moving,
    keep their energy at it; at 1.05 x the exact step it grows without bound. One bond's step (the
    bound that counted one contact per pair of bodies) is twice too long."""
    ratio, shear = 0.2, 1.0e8
    velocity = np.random.default_rng(1).uniform(-1e-4, 1e-4, (2, 6))
    model, q, rot = _bonded_pair(ratio, shear, velocity)
    omega, mass = _linearised_omega(model, ratio, q, rot, shear)
    k_n = 1.0e9 * math.pi * BOND_RADIUS**2
    parallel = 2.0 / math.sqrt(4 * k_n * (1.0 / mass + 1.0 / mass))
    assert 2.0 / omega == pytest.approx(parallel, rel=0.01)
    assert 0.95 * parallel < model.critical_time_step < parallel
    assert model.critical_time_step < 2.0 / omega
    one_bond = 2.0 / math.sqrt(k_n * 2.0 / mass)
    assert one_bond / (2.0 / omega) == pytest.approx(2.0, rel=0.01)
    steps = 2000
    assert _kinetic_energy_growth(model, model.critical_time_step, steps) < 3.0
    with pytest.raises(wd.ConfigError, match="critical time step"):
        wd.Solver(model, max_critical_fraction=1.0).check_time_step(1.05 * 2.0 / omega)
    model.critical_time_step = one_bond  # what a bound of one contact per pair of bodies allowed
    assert _kinetic_energy_growth(model, 1.05 * 2.0 / omega, steps) > 1e6


def test_crossed_touching_dual_spheres_stay_within_the_bound():
    """At centre distance ratio 1 the four bonds' normals lie 45 degrees apart: the bound (four
    parallel springs, the lever arms at their largest) is safe, not tight."""
    velocity = np.random.default_rng(2).uniform(-1e-4, 1e-4, (2, 6))
    model, q, rot = _bonded_pair(1.0, 1.0e9, velocity)
    omega, _ = _linearised_omega(model, 1.0, q, rot, 1.0e9)
    assert 0.5 * 2.0 / omega < model.critical_time_step < 2.0 / omega


def test_the_rayleigh_step_of_dual_spheres_counts_their_contacts():
    """Hertz-Mindlin has no spring at rest: the Rayleigh step alone sets dt, and between dual
    spheres it is the component's shortened by sqrt(f), f = 4 max(w_n m, w_t m / 3.5) with m the
    mass of a free sphere of the component's radius (against a wall 2 max(...), less)."""
    t = dual_sphere(2.0 * R, 0.2)
    props = t.mass_properties(RHO)
    w_n = 1.0 / props.mass + (0.2 * R) ** 2 / props.principal_moments[1]
    _, w_t = contact_inverse_masses(props, t.radii)  # checked against brute force above
    sphere_mass = 4.0 / 3.0 * math.pi * R**3 * RHO
    f = 4 * max(w_n * sphere_mass, w_t * sphere_mass / 3.5)
    b = wd.ModelBuilder()
    b.add_material(_soil())
    b.add_bodies(t, np.array([(0.0, 0.0, 0.02), (0.0, 0.0, 0.04)]), "soil")
    b.add_plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), "soil")
    model = b.finalize("cpu")
    assert math.isinf(model.critical_time_step)
    assert model.rayleigh_time_step == pytest.approx(rayleigh_time_step(R, RHO, G, NU) / math.sqrt(f), rel=1e-9)
    assert 3.3 < f < 3.4  # 1.83 x the spheres' omega
    # a free sphere of the same material shares one contact with each component of a body
    # (f = 2 max(...) = 1.84 < 3.35): it leaves the step as the two bodies set it
    b.add_particle((0.0, 0.0, 0.06), R, "soil")
    assert b.finalize("cpu").rayleigh_time_step == model.rayleigh_time_step


def _impact_model(kind):
    """A head-on Hertz impact at 2 m/s (restitution 0.999, no friction) of two spheres or two
    crossed dual spheres."""
    b = wd.ModelBuilder(gravity=(0.0, 0.0, 0.0), conventions="edem")
    b.add_material(_soil(restitution=0.999, friction=0.0))
    v = np.array([(0.0, 0.0, 1.0), (0.0, 0.0, -1.0)])
    if kind == "spheres":
        b.add_particles(np.array([(0.0, 0.0, 0.0), (0.0, 0.0, 2.0 * R + 5e-4)]), R, "soil", velocities=v)
    else:
        q, rot = _crossed(0.2, 5e-4)
        b.add_bodies(dual_sphere(2.0 * R, 0.2), q, "soil", rotations=rot, velocities=v)
    return b.finalize("cpu")


def _energy_ratio(model, dt):
    """Kinetic energy after / before the impact at step dt (s); inf if it blows up."""
    state, solver = model.state(), wd.Solver(model, max_rayleigh_fraction=1.0)

    def energy():
        if not model.body_count:
            return 0.5 * float(model.particle_mass[0]) * (state.particle_qd.numpy().astype(float) ** 2).sum()
        w = state.body_omega.numpy().astype(float)
        return 0.5 * float(model.body_mass.numpy()[0]) * (state.body_qd.numpy().astype(float) ** 2).sum() + 0.5 * (
            state.body_angular_momentum.numpy().astype(float) * w).sum()

    e0 = energy()
    try:
        solver.advance(state, dt, int(0.02 / dt))
    except wd.SimulationError:
        return math.inf
    return energy() / e0


def test_a_dual_sphere_impact_needs_the_shorter_rayleigh_step():
    """At 0.35 of their own model's Rayleigh step two crossed dual spheres bounce off each other
    as two spheres do at 0.35 of theirs, keeping their energy to a few %. Two spheres gain energy
    from 0.85 of their step on, the dual spheres from 0.6 of it: at 0.65, which the Rayleigh step
    of the component sphere alone allowed, they leave with three times the energy they came with
    (a single impact: fewer and softer contacts than a bed's). The solver refuses that step."""
    spheres, bodies = _impact_model("spheres"), _impact_model("crossed")
    sphere_step = rayleigh_time_step(R, RHO, G, NU)
    assert spheres.rayleigh_time_step == sphere_step
    assert _energy_ratio(spheres, 0.35 * sphere_step) == pytest.approx(1.0, abs=0.02)
    assert _energy_ratio(bodies, 0.35 * bodies.rayleigh_time_step) == pytest.approx(1.0, abs=0.05)
    assert _energy_ratio(spheres, 0.65 * sphere_step) == pytest.approx(1.0, abs=0.05)
    with pytest.raises(wd.ConfigError, match="Rayleigh time step"):
        wd.Solver(bodies, max_rayleigh_fraction=1.0).check_time_step(0.65 * sphere_step)
    bodies.rayleigh_time_step = sphere_step  # the component's Rayleigh step alone
    assert _energy_ratio(bodies, 0.65 * sphere_step) > 2.5
