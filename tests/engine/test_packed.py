"""Packed particle data (warpdem/kernels/packed.py): the model's properties and the state's
spheres are 16-byte vectors, read and written field by field through views. The views must
give exactly what was built, and writing positions must leave the radii in place."""
import math

import numpy as np
import warp as wp
from helpers import soft_material

import warpdem as wd


def test_views_of_the_packed_arrays_hold_what_was_built(device):
    rng = np.random.default_rng(3)
    q = rng.uniform(0, 0.05, (11, 3))
    r = rng.uniform(0.002, 0.004, 11)
    b = wd.ModelBuilder(gravity=(0, 0, 0))
    b.add_material(soft_material("soil", density=2500.0))
    b.add_material(soft_material("steel", density=7800.0))
    b.add_particles(q[:6], r[:6], "soil")
    b.add_particles(q[6:], r[6:], ["steel", "soil", "steel", "steel", "soil"], fixed=True)
    model = b.finalize(device)
    material = np.array([0] * 6 + [1, 0, 1, 1, 0])
    density = np.where(material == 1, 7800.0, 2500.0)
    mass = 4.0 / 3.0 * math.pi * r**3 * density
    fixed = np.arange(11) >= 6
    np.testing.assert_allclose(model.particle_radius.numpy(), r, rtol=1e-7)
    np.testing.assert_array_equal(model.particle_material.numpy(), material)
    np.testing.assert_allclose(model.particle_inv_mass.numpy(), np.where(fixed, 0.0, 1.0 / mass), rtol=1e-6)
    np.testing.assert_allclose(model.particle_inv_inertia.numpy(), np.where(fixed, 0.0, 1.0 / (0.4 * mass * r**2)),
                               rtol=1e-6)

    state = model.state()
    sphere = state.particle_sphere.numpy()
    np.testing.assert_allclose(sphere[:, :3], q, rtol=1e-7)
    np.testing.assert_allclose(sphere[:, 3], r, rtol=1e-7)
    moved = q + 0.01
    state.particle_q.assign(wp.array(moved, dtype=wp.vec3, device=device))
    sphere = state.particle_sphere.numpy()
    np.testing.assert_allclose(sphere[:, :3], moved, rtol=1e-7)
    np.testing.assert_allclose(sphere[:, 3], r, rtol=1e-7)  # the radii stay where they are
    np.testing.assert_allclose(state.particle_q.numpy(), moved, rtol=1e-7)
