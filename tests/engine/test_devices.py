"""CPU and CUDA give the same results within float32 tolerance."""
import numpy as np
import pytest
from helpers import soft_material

import warpdem as wd


def _bed(device, steps=60):
    rng = np.random.default_rng(3)
    g = np.stack(np.meshgrid(*[np.arange(7)] * 3, indexing="ij"), -1).reshape(-1, 3)
    q = (g + 0.5) * 0.0052 + rng.uniform(-2e-4, 2e-4, g.shape)
    b = wd.ModelBuilder()
    b.add_material(soft_material(restitution=0.5, friction=0.5, rolling=0.1))
    b.add_particles(q, rng.uniform(0.0022, 0.0026, len(q)), "soil", velocities=rng.normal(0, 0.05, q.shape))
    b.add_box((0, 0, 0), (0.0364, 0.0364, 1.0), "soil")
    model = b.finalize(device)
    state, solver = model.state(), wd.Solver(model)
    dt = 0.3 * model.rayleigh_time_step
    for _ in range(steps):
        solver.step(state, dt)
    return state.particle_q.numpy(), state.particle_qd.numpy(), state.boundary_force.numpy()


@pytest.mark.gpu
def test_cpu_and_cuda_agree():
    q_cpu, v_cpu, f_cpu = _bed("cpu")
    q_gpu, v_gpu, f_gpu = _bed("cuda:0")
    assert np.abs(v_cpu).max() > 0.05  # things moved and collided
    np.testing.assert_allclose(q_gpu, q_cpu, atol=1e-6)  # 1e-6 m against 2.4 mm particles
    np.testing.assert_allclose(v_gpu, v_cpu, atol=1e-3 * np.abs(v_cpu).max())
    np.testing.assert_allclose(f_gpu, f_cpu, atol=1e-3 * np.abs(f_cpu).max())
