"""Momentum conservation in a frictional, rolling-resistant cloud with no boundaries."""
import numpy as np
from helpers import soft_material

import warpdem as wd


def test_linear_and_angular_momentum_conserved(device):
    rng = np.random.default_rng(7)
    n_side = 6
    g = np.stack(np.meshgrid(*[np.arange(n_side)] * 3, indexing="ij"), -1).reshape(-1, 3) * 0.02
    q = g + rng.uniform(-2e-3, 2e-3, g.shape)
    radii = rng.uniform(0.006, 0.0095, len(q))
    vel = rng.normal(0, 0.3, q.shape) - 0.3 * (q - q.mean(0))  # converging: many collisions
    omega = rng.normal(0, 20.0, q.shape)
    b = wd.ModelBuilder(gravity=(0, 0, 0))
    b.add_material(soft_material(restitution=0.5, friction=0.5, rolling=0.1))
    b.add_particles(q, radii, "soil", velocities=vel, angular_velocities=omega)
    model = b.finalize(device)
    state, solver = model.state(), wd.Solver(model)
    mass = model.particle_mass.astype(np.float64)
    inertia = 0.4 * mass * model.particle_radius.numpy().astype(np.float64) ** 2

    def momenta():
        x = state.particle_q.numpy().astype(np.float64)
        v = state.particle_qd.numpy().astype(np.float64)
        w = state.particle_omega.numpy().astype(np.float64)
        p = (mass[:, None] * v).sum(0)
        L = (np.cross(x, mass[:, None] * v) + inertia[:, None] * w).sum(0)
        scale_p = (mass * np.linalg.norm(v, axis=1)).sum()
        scale_L = (np.linalg.norm(np.cross(x, mass[:, None] * v), axis=1) + inertia * np.linalg.norm(w, axis=1)).sum()
        ke = 0.5 * (mass * (v * v).sum(1)).sum()
        return p, L, scale_p, scale_L, ke

    p0, L0, sp, sL, ke0 = momenta()
    dt = 0.2 * model.rayleigh_time_step
    contacts = 0
    for _ in range(1500):
        solver.step(state, dt)
        i, partner, active, _ = state.contact_list.entries()
        pairs = {(min(a, b), max(a, b)) for a, b in zip(i[active], partner[active])}
        contacts = max(contacts, len(pairs))  # particle pairs in contact at once
    p1, L1, _, _, ke1 = momenta()
    assert ke1 < 0.8 * ke0  # collisions happened and dissipated energy
    assert contacts > 20
    np.testing.assert_allclose(p1, p0, atol=2e-6 * sp)
    np.testing.assert_allclose(L1, L0, atol=2e-5 * sL)
