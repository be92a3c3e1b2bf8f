"""Tangential contact: oblique impact, sliding to rolling, rolling resistance."""
import math

import numpy as np
import pytest
from helpers import soft_material

import warpdem as wd
from warpdem.materials import effective_youngs_modulus

R = 0.01
G_STIFF = 1.0e7  # Pa: stiff enough that the equilibrium overlap is small against R


def _sphere_on_plane(device, mu, e, rolling=0.0, velocity=(0, 0, 0), gravity=-9.81, height=None):
    b = wd.ModelBuilder(gravity=(0, 0, gravity))
    mat = soft_material(restitution=e, friction=mu, rolling=rolling, shear=G_STIFF)
    b.add_material(mat)
    mass = 4 / 3 * math.pi * R**3 * mat.density
    if height is None:  # rest at the static Hertz overlap
        e_eff = effective_youngs_modulus(mat, mat)
        height = R - (mass * abs(gravity) / (4 / 3 * e_eff * math.sqrt(R))) ** (2 / 3)
    b.add_particle((0, 0, height), R, "soil", velocity=velocity)
    b.add_plane((0, 0, 0), (0, 0, 1), "soil")
    model = b.finalize(device)
    return model, model.state(), wd.Solver(model), mass


def _oblique(device, vt, vn=0.2, mu=0.3, e=0.5):
    model, state, solver, _ = _sphere_on_plane(device, mu, e, velocity=(vt, 0, -vn), gravity=0.0, height=R + 1e-6)
    dt = 0.05 * model.rayleigh_time_step
    for _ in range(20000):
        solver.step(state, dt)
        if state.particle_q.numpy()[0, 2] > R + 1e-4:  # rebounded and left the plane
            break
    v = state.particle_qd.numpy()[0].copy()
    w = state.particle_omega.numpy()[0].copy()
    return v, w


def test_oblique_impact_gross_sliding_matches_rigid_body_theory(device):
    mu, e, vn = 0.3, 0.5, 0.2
    vt = 2.0 * 3.5 * mu * (1 + e) * vn  # well inside gross sliding: slip never stops
    v, w = _oblique(device, vt, vn, mu, e)
    assert v[2] == pytest.approx(e * vn, rel=0.02)
    assert v[0] == pytest.approx(vt - mu * (1 + e) * vn, rel=0.02)
    assert w[1] * R == pytest.approx(2.5 * mu * (1 + e) * vn, rel=0.02)


def test_oblique_impact_trends(device):
    """Standard DEM verification (Wu, Thornton & Li 2003; Chung & Ooi 2011 test 6): the recoil
    spin grows with incident angle while the contact sticks, then saturates at the gross-sliding
    value 2.5 mu (1+e) v_n / R; the tangential rebound ratio falls then recovers to
    1 - mu (1+e) v_n / v_t."""
    mu, e, vn = 0.3, 0.5, 0.2
    psi = np.array([0.1, 0.3, 0.6, 1.0, 1.5, 2.5, 4.0])  # v_t / (mu (1+e) v_n)
    spin, ratio = [], []
    for p in psi:
        vt = p * mu * (1 + e) * vn
        v, w = _oblique(device, vt, vn, mu, e)
        spin.append(w[1] * R / (mu * (1 + e) * vn))
        ratio.append(v[0] / vt)
    spin = np.array(spin)
    assert np.all(np.diff(spin[:5]) > 0)  # grows while sticking
    assert spin.max() <= 2.5 * 1.02  # never above the Coulomb-limited spin
    assert spin[-1] == pytest.approx(2.5, rel=0.02)  # gross sliding
    assert ratio[-1] == pytest.approx(1 - 1 / psi[-1], rel=0.02)
    assert np.all(np.asarray(ratio) < 1.0)


def test_sliding_then_rolling(device):
    mu, v0 = 0.3, 0.5
    model, state, solver, _ = _sphere_on_plane(device, mu, 0.3, velocity=(v0, 0, 0))
    dt = 0.2 * model.rayleigh_time_step
    t_roll = 2 * v0 / (7 * mu * 9.81)
    steps = int(1.5 * t_roll / dt)
    vx, wy = [], []
    for _ in range(steps):
        solver.step(state, dt)
        vx.append(state.particle_qd.numpy()[0, 0])
        wy.append(state.particle_omega.numpy()[0, 1])
    vx, wy = np.array(vx), np.array(wy)
    t = dt * np.arange(1, steps + 1)
    sliding = t < 0.8 * t_roll
    a = np.polyfit(t[sliding], vx[sliding], 1)[0]
    alpha = np.polyfit(t[sliding], wy[sliding], 1)[0]
    assert a == pytest.approx(-mu * 9.81, rel=0.02)
    assert alpha == pytest.approx(2.5 * mu * 9.81 / R, rel=0.02)
    assert vx[-1] == pytest.approx(5 / 7 * v0, rel=0.01)
    assert wy[-1] * R == pytest.approx(5 / 7 * v0, rel=0.01)
    # transition time: slip speed v - wR reaches zero at t_roll
    slip = vx - wy * R
    t_stick = t[np.argmax(slip < 1e-3 * v0)]
    assert t_stick == pytest.approx(t_roll, rel=0.03)


def test_rolling_resistance_decelerates_at_five_sevenths_mu_r_g(device):
    mu_r, v0 = 0.05, 0.3
    model, state, solver, _ = _sphere_on_plane(device, 0.5, 0.3, rolling=mu_r, velocity=(v0, 0, 0))
    state.particle_omega.assign(np.array([[0.0, v0 / R, 0.0]], dtype=np.float32))  # start rolling
    dt = 0.2 * model.rayleigh_time_step
    steps = int(0.3 * v0 / (5 / 7 * mu_r * 9.81) / dt)
    vx = []
    for _ in range(steps):
        solver.step(state, dt)
        vx.append(state.particle_qd.numpy()[0, 0])
    t = dt * np.arange(1, steps + 1)
    a = np.polyfit(t[steps // 10 :], np.array(vx)[steps // 10 :], 1)[0]
    assert a == pytest.approx(-5 / 7 * mu_r * 9.81, rel=0.03)


def test_coulomb_limit_holds_for_any_damping_and_slip(device):
    """|F_t| <= mu F_n at every step even with strong damping and fast slip."""
    mu = 0.4
    model, state, solver, _ = _sphere_on_plane(device, mu, 0.1, velocity=(3.0, 0, -0.5), gravity=0.0, height=R + 1e-6)
    dt = 0.02 * model.rayleigh_time_step
    seen = 0
    for _ in range(3000):
        solver.step(state, dt)
        f = state.particle_f.numpy()[0]
        if f[2] > 0:
            seen += 1
            assert math.hypot(f[0], f[1]) <= mu * f[2] * (1 + 1e-5) + 1e-9
    assert seen > 50
