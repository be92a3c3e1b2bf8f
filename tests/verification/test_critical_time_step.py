"""The critical time step of contacts that are stiff at rest (JKR, hysteretic springs, bonds):
its closed form, the oscillation it stands for, and what happens to a bed beyond it."""
import math

import numpy as np
import pytest
from helpers import soft_material

import warpdem as wd
from warpdem.materials import (
    effective_shear_modulus,
    effective_youngs_modulus,
    jkr_zero_load_contact_radius,
    resting_contact_stiffness,
)

R = 0.002  # m
GAMMA = 5.5  # J/m^2, seed 002's soil


def _jkr_pair(device, speed: float = 0.0):
    """Two spheres resting on each other at JKR's zero-load overlap a_0^2 / (3 R*), no gravity;
    sphere 1 moves sideways at ``speed`` (m/s) and sphere 0 the other way."""
    b = wd.ModelBuilder(gravity=(0, 0, 0))
    mat = soft_material(restitution=0.99, friction=1.0)
    b.add_material(mat)
    b.set_interaction("soil", "soil", wd.Interaction(restitution=0.99, static_friction=1.0, law="jkr",
                                                     params={"surface_energy": GAMMA}))
    a0 = jkr_zero_load_contact_radius(R / 2, effective_youngs_modulus(mat, mat), GAMMA)
    overlap = a0**2 / (3 * R / 2)
    b.add_particle((0, 0, 0), R, "soil", velocity=(0, -speed, 0))
    b.add_particle((2 * R - overlap, 0, 0), R, "soil", velocity=(0, speed, 0))
    return b.finalize(device), mat


def test_critical_time_step_closed_forms(device):
    mat = soft_material()
    e_eff, g_eff = effective_youngs_modulus(mat, mat), effective_shear_modulus(mat, mat)
    model, _ = _jkr_pair(device)
    m = model.particle_mass[0]
    a0 = jkr_zero_load_contact_radius(R / 2, e_eff, GAMMA)
    # the tangential spring 8 G* a0 turns the spheres too: 1/m + R^2/I = 3.5/m each
    omega = math.sqrt(max(2 * e_eff * a0 * 2 / m, 8 * g_eff * a0 * 7 / m))
    assert model.critical_time_step == pytest.approx(2 / omega, rel=1e-5)

    # hysteretic spring: unloading k2 = k1 / e^2; a wall is immovable (1/m of one sphere), so the
    # pair of spheres is the faster
    b = wd.ModelBuilder()
    b.add_material(mat)
    spring = {"loading_stiffness": 1.0e3, "tangential_stiffness_ratio": 0.5}
    b.set_interaction("soil", "soil", wd.Interaction(0.5, 0.5, law="hysteretic_spring", params=spring))
    b.add_particles(np.array([(0, 0, 0.01), (0.01, 0, 0.01)]), R, "soil")
    b.add_plane((0, 0, 0), (0, 0, 1), "soil")
    m = b.finalize(device)
    mass = m.particle_mass[0]
    assert m.critical_time_step == pytest.approx(2 / math.sqrt(max(1.0e3 / 0.25 * 2 / mass, 500.0 * 7 / mass)),
                                                 rel=1e-5)

    # a bond adds k_n A, k_s A and its moment stiffness to the law's springs
    bond = dict(bond_radius=0.5 * R, bond_normal_stiffness=1.0e10, bond_shear_stiffness=4.0e9,
                bond_critical_normal_stress=1e6, bond_critical_shear_stress=1e6)
    kn, kt, kr = resting_contact_stiffness(wd.Interaction(0.5, 0.5, params=bond), e_eff, g_eff, R / 2)
    area, polar = math.pi * (0.5 * R) ** 2, 0.5 * math.pi * (0.5 * R) ** 4
    assert (kn, kt, kr) == pytest.approx((1.0e10 * area, 4.0e9 * area, max(1.0e10 * 0.5 * polar, 4.0e9 * polar)))

    # Hertz-Mindlin has no spring at rest: the Rayleigh step alone limits dt
    b = wd.ModelBuilder()
    b.add_material(mat)
    b.add_particle((0, 0, 0), R, "soil")
    hm = b.finalize(device)
    assert math.isinf(hm.critical_time_step) and hm.describe()["critical_time_step_s"] is None
    assert wd.Solver(hm).max_time_step == pytest.approx(0.4 * hm.rayleigh_time_step)


def test_a_resting_jkr_contact_oscillates_at_the_frequency_the_critical_step_assumes(device):
    """Sheared sideways, two spheres held by JKR adhesion at zero load swing about their contact,
    the tangential spring S_t = 8 G* a_0 turning both: omega^2 = 2 S_t (1/m + l^2/I), l = R - d/2
    the lever to the contact point. The critical step takes l = R: 2/omega, 1.4 % short here."""
    model, mat = _jkr_pair(device, speed=1.0e-4)
    state, solver = model.state(), wd.Solver(model)
    a0 = jkr_zero_load_contact_radius(R / 2, effective_youngs_modulus(mat, mat), GAMMA)
    lever = R - 0.5 * a0**2 / (3 * R / 2)
    m = model.particle_mass[0]
    omega = math.sqrt(2 * 8 * effective_shear_modulus(mat, mat) * a0 * (1 / m + lever**2 / (0.4 * m * R**2)))
    period = 2 * math.pi / omega
    assert 2 / omega == pytest.approx(model.critical_time_step, rel=0.02)
    assert model.critical_time_step < 2 / omega
    dt = period / 400
    force = []
    for _ in range(1300):  # three periods and a bit
        solver.step(state, dt)
        force.append(state.particle_f.numpy()[1, 1])
    force = np.array(force)
    up = np.where((force[:-1] < 0) & (force[1:] >= 0))[0]
    crossings = up + force[up] / (force[up] - force[up + 1])  # linear interpolation between steps
    assert len(crossings) >= 3
    assert np.diff(crossings).mean() * dt == pytest.approx(period, rel=2e-3)
    assert state.particle_q.numpy()[1, 0] - state.particle_q.numpy()[0, 0] < 2 * R  # still stuck together


def _jkr_bed(device, n: int = 1000):
    rng = np.random.default_rng(0)
    r0 = 0.0025
    spacing = 2.52 * r0
    nx = int(round((n / 0.5) ** (1 / 3)))
    nz = int(np.ceil(n / nx**2))
    g = np.stack(np.meshgrid(np.arange(nx), np.arange(nx), np.arange(nz), indexing="ij"), -1).reshape(-1, 3)[:n]
    b = wd.ModelBuilder()
    b.add_material(wd.Material("soil", density=2550.0, poisson_ratio=0.38, shear_modulus=1.0e6, restitution=0.6,
                               static_friction=0.6, rolling_friction=0.05))
    b.set_interaction("soil", "soil", wd.Interaction(0.6, 0.6, 0.05, law="jkr", params={"surface_energy": GAMMA}))
    b.add_particles((g + 0.5) * spacing + rng.uniform(-0.05, 0.05, g.shape) * spacing,
                    r0 * rng.uniform(0.8, 1.2, n), "soil")
    b.add_box((0, 0, 0), (nx * spacing, nx * spacing, 10.0), "soil")
    return b.finalize(device)


def test_a_cohesive_bed_beyond_the_critical_fraction_keeps_spinning(device):
    """A 1000-particle JKR bed (seed 002's gamma on the soil-bin benchmark's soil) collapses and
    comes to rest at a quarter of the critical step; at 0.6 of it the same 0.16 s leave its
    particles spinning tens of times faster, and faster than earlier in the run."""
    spin = {}
    for fraction in (0.25, 0.6):
        model = _jkr_bed(device)
        state, solver = model.state(), wd.Solver(model, max_critical_fraction=1.0)
        dt = fraction * model.critical_time_step
        history = []
        for _ in range(2):
            solver.advance(state, dt, int(round(0.08 / dt)))
            history.append(np.linalg.norm(state.particle_omega.numpy(), axis=1).mean())
        spin[fraction] = history
    assert spin[0.25][1] < spin[0.25][0]  # dissipating
    assert spin[0.6][1] > spin[0.6][0]  # amplified
    assert spin[0.6][1] > 20 * spin[0.25][1]


def test_the_solver_refuses_a_step_beyond_its_critical_fraction(device):
    model, _ = _jkr_pair(device)
    state, solver = model.state(), wd.Solver(model)
    assert solver.max_time_step == pytest.approx(0.25 * model.critical_time_step)
    with pytest.raises(wd.ConfigError, match=r"of the critical time step .* \(max_critical_fraction\)"):
        solver.advance(state, 0.3 * model.critical_time_step, 1)
    with pytest.raises(wd.ConfigError, match="max_critical_fraction = 0.0"):
        wd.Solver(model, max_critical_fraction=0.0)
    solver.advance(state, solver.max_time_step, 1)
