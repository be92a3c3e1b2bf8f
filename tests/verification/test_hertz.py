"""Hertz normal impact and restitution against theory."""
import math

import numpy as np
import pytest
from helpers import hertz_impact, soft_material
from scipy.integrate import quad

import warpdem as wd
from warpdem.materials import damping_ratio, edem_damping_ratio, effective_youngs_modulus, hertz_restitution

R = 0.01  # m
V = 0.5  # m/s approach speed of each body


def _impact(device, wall: str, restitution: float, restitution_model="exact"):
    """Head-on impact of two equal spheres (wall='sphere') or a sphere on a plane."""
    b = wd.ModelBuilder(gravity=(0, 0, 0), restitution_model=restitution_model)
    mat = soft_material(restitution=restitution)
    b.add_material(mat)
    gap = 1e-5
    if wall == "sphere":
        b.add_particle((-R - gap, 0, 0), R, "soil", velocity=(V, 0, 0))
        b.add_particle((R + gap, 0, 0), R, "soil", velocity=(-V, 0, 0))
    else:
        b.add_particle((0, 0, R + gap), R, "soil", velocity=(0, 0, -V))
        b.add_plane((0, 0, 0), (0, 0, 1), "soil")
    model = b.finalize(device)
    state, solver = model.state(), wd.Solver(model)
    dt = 0.01 * model.rayleigh_time_step
    overlap, force, vel = [], [], []
    for _ in range(4000):
        # the force of a step is evaluated at its start (copy: CPU arrays share memory)
        q = state.particle_q.numpy().copy()
        solver.step(state, dt)
        f = state.particle_f.numpy()[0]
        ov = (2 * R - np.linalg.norm(q[1] - q[0])) if wall == "sphere" else R - q[0, 2]
        overlap.append(ov)
        force.append(abs(f[0]) if wall == "sphere" else f[2])
        vel.append(state.particle_qd.numpy()[0].copy())
    mass = 4 / 3 * math.pi * R**3 * mat.density
    m_eff, r_eff = (mass / 2, R / 2) if wall == "sphere" else (mass, R)
    e_eff = effective_youngs_modulus(mat, mat)
    v_rel = 2 * V if wall == "sphere" else V
    return np.array(overlap), np.array(force), np.array(vel), dt, (m_eff, r_eff, e_eff, v_rel)


@pytest.mark.parametrize("wall", ["sphere", "plane"])
def test_elastic_hertz_impact(device, wall):
    overlap, force, vel, dt, (m_eff, r_eff, e_eff, v) = _impact(device, wall, 1.0)
    d_max, f_max, t_c = hertz_impact(m_eff, r_eff, e_eff, v)
    assert force.max() == pytest.approx(f_max, rel=0.02)
    assert overlap.max() == pytest.approx(d_max, rel=0.02)
    in_contact = overlap > 0
    assert in_contact.sum() * dt == pytest.approx(t_c, rel=0.02)
    # the force-overlap curve is Hertz's at every contact step (loading and unloading)
    sel = overlap > 0.05 * d_max
    hertz = 4 / 3 * e_eff * math.sqrt(r_eff) * overlap[sel] ** 1.5
    assert np.max(np.abs(force[sel] - hertz) / hertz) < 0.02
    # elastic: the rebound speed equals the impact speed
    speed = np.linalg.norm(vel[-1])
    assert speed == pytest.approx(V, rel=0.01)


@pytest.mark.parametrize("e", [0.3, 0.6, 0.9])
@pytest.mark.parametrize("wall", ["sphere", "plane"])
def test_restitution(device, wall, e):
    _, _, vel, _, _ = _impact(device, wall, e)
    rebound = np.linalg.norm(vel[-1])
    assert rebound / V == pytest.approx(e, rel=0.02)


def test_edem_damping_formula_gives_predicted_restitution(device):
    """With EDEM's literal beta(e), the DEM rebound matches the independent ODE solution."""
    _, _, vel, _, _ = _impact(device, "plane", 0.3, restitution_model="edem")
    predicted = hertz_restitution(edem_damping_ratio(0.3))
    assert predicted > 0.35  # EDEM's formula is far from the 0.3 asked for
    assert np.linalg.norm(vel[-1]) / V == pytest.approx(predicted, rel=0.02)


def test_restitution_ode_against_quadrature():
    """hertz_restitution(0) = 1 and the contact duration integral of the elastic case."""
    assert hertz_restitution(0.0) == pytest.approx(1.0, abs=1e-6)
    integral, _ = quad(lambda x: 1.0 / math.sqrt(1.0 - x**2.5), 0.0, 1.0)
    assert 2 * integral == pytest.approx(2.94320, rel=1e-4)
    for e in (0.3, 0.6, 0.9):
        assert hertz_restitution(damping_ratio(e)) == pytest.approx(e, abs=1e-6)
