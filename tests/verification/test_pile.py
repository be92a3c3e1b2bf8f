"""Cohesion makes the difference: a released column of soil keeps a steeper heap with JKR."""
import numpy as np
from helpers import soft_material

import warpdem as wd

R = 0.002


def _heap_angle(device, law, **params):
    rng = np.random.default_rng(5)
    n = 8
    g = np.stack(np.meshgrid(np.arange(n), np.arange(n), np.arange(2 * n), indexing="ij"), -1).reshape(-1, 3)
    q = (g - [n / 2 - 0.5, n / 2 - 0.5, -0.5]) * 2.02 * R + rng.uniform(-0.05, 0.05, g.shape) * R
    b = wd.ModelBuilder()
    b.add_material(soft_material(restitution=0.3, friction=0.5, rolling=0.1))
    b.set_interaction("soil", "soil", wd.Interaction(0.3, 0.5, 0.1, law=law, params=params))
    b.add_particles(q, R * rng.uniform(0.95, 1.05, len(q)), "soil")
    b.add_plane((0, 0, 0), (0, 0, 1), "soil")
    model = b.finalize(device)
    state, solver = model.state(), wd.Solver(model)
    dt = min(0.35 * model.rayleigh_time_step, solver.max_time_step)  # JKR: its critical step's limit
    for _ in range(int(0.25 / dt)):
        solver.step(state, dt)
    x = state.particle_q.numpy()
    radial = np.hypot(x[:, 0], x[:, 1])
    height = np.percentile(x[:, 2], 98) + R
    base = np.percentile(radial, 95) + R
    return np.degrees(np.arctan(height / base)), np.abs(state.particle_qd.numpy()).max()


def test_jkr_keeps_a_steeper_heap(device):
    plain, _ = _heap_angle(device, "hertz_mindlin")
    cohesive, _ = _heap_angle(device, "jkr", surface_energy=0.5)
    assert cohesive > plain + 10.0, (plain, cohesive)
