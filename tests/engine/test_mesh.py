"""Particle-mesh contact against the analytic plane and against moving-wall theory."""
import math

import numpy as np
import pytest
from helpers import box_mesh, soft_material

import warpdem as wd

R = 0.01


def square_mesh(half: float, axis: int = 2):
    """Two triangles spanning [-half, half]^2, normal +axis (vertices in the mesh frame)."""
    v = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]], dtype=float)
    v = np.roll(v, axis - 2, axis=1)
    return v, np.array([0, 1, 2, 0, 2, 3])


def _bounce(device, use_mesh: bool):
    b = wd.ModelBuilder(gravity=(0, 0, -9.81))
    b.add_material(soft_material(restitution=0.6, friction=0.3, rolling=0.02))
    b.add_particle((0, 0, R + 2e-3), R, "soil", velocity=(0.3, 0.1, -0.4), angular_velocity=(1.0, -2.0, 0.5))
    if use_mesh:
        v, f = square_mesh(1.0)
        b.add_mesh(v, f, "soil")
    else:
        b.add_plane((0, 0, 0), (0, 0, 1), "soil")
    model = b.finalize(device)
    state, solver = model.state(), wd.Solver(model)
    dt = 0.05 * model.rayleigh_time_step
    traj = []
    for _ in range(3000):
        solver.step(state, dt)
        traj.append(np.concatenate([state.particle_q.numpy()[0], state.particle_qd.numpy()[0],
                                    state.particle_omega.numpy()[0]]))
    return np.array(traj), state.boundary_force.numpy()[0].copy()


def test_sphere_on_mesh_plane_matches_analytic_plane(device):
    plane, f_plane = _bounce(device, use_mesh=False)
    mesh, f_mesh = _bounce(device, use_mesh=True)
    assert np.abs(plane[:, 3:6]).max() > 0.1  # it moved and bounced
    np.testing.assert_allclose(mesh[:, :3], plane[:, :3], atol=1e-6)
    np.testing.assert_allclose(mesh[:, 3:], plane[:, 3:], atol=1e-4 * np.abs(plane[:, 3:]).max())
    # float32: the mesh path rounds differently (barycentric closest point), so compare at the
    # force scale; on an H100 the largest difference seen was 1.6e-7 N against 0.1 N
    np.testing.assert_allclose(f_mesh, f_plane, rtol=1e-4, atol=1e-5 * np.abs(f_plane).max())


@pytest.mark.parametrize("e", [0.6, 1.0])
def test_moving_wall_launches_particle_at_one_plus_e_times_wall_speed(device, e):
    """A massive wall moving at V hits a particle at rest: it leaves at (1 + e) V, and the
    impulse the wall received is -m (1 + e) V."""
    V = 0.2
    b = wd.ModelBuilder(gravity=(0, 0, 0))
    b.add_material(soft_material(restitution=e, friction=0.0))
    b.add_particle((0.0, 0, 0), R, "soil")
    v, f = box_mesh((-0.05, -0.05, -0.05), (0.0, 0.05, 0.05))  # tool face at x = 0 of its frame
    b.add_mesh(v, f, "soil", position=(-R - 1e-4, 0, 0), motion=[wd.MotionSegment(0.0, (V, 0, 0))], name="blade")
    model = b.finalize(device)
    state, solver = model.state(), wd.Solver(model)
    dt = 0.05 * model.rayleigh_time_step
    impulse = np.zeros(3)
    for _ in range(4000):
        solver.step(state, dt)
        impulse += state.mesh_force(model)[0] * dt
    mass = model.particle_mass[0]
    vx = state.particle_qd.numpy()[0, 0]
    assert vx == pytest.approx((1 + e) * V, rel=0.02)
    assert impulse[0] == pytest.approx(-mass * vx, rel=1e-3)
    # the blade is where its motion says
    x = state.mesh_transform.numpy()[0][:3]
    assert x[0] == pytest.approx(-R - 1e-4 + V * (state.time - dt), abs=1e-6)


def test_rotating_paddle_hits_at_its_surface_speed(device):
    """A paddle spinning at w about z strikes a particle at radius r: v = (1 + e) w r."""
    w, r, e = 2.0, 0.1, 0.8
    b = wd.ModelBuilder(gravity=(0, 0, 0))
    b.add_material(soft_material(restitution=e, friction=0.0))
    # paddle: a thin plate along +x (0 .. 0.2 m) with its face at y = 0 facing +y
    v, f = box_mesh((0.0, -0.02, -0.02), (0.2, 0.0, 0.02))
    b.add_mesh(v, f, "soil", motion=[wd.MotionSegment(0.0, angular_velocity=(0, 0, w))])
    angle = (R + 1e-4) / r  # start just short of the particle
    b.add_particle((r * math.cos(angle) , r * math.sin(angle), 0.0), R, "soil")
    model = b.finalize(device)
    state, solver = model.state(), wd.Solver(model)
    dt = 0.05 * model.rayleigh_time_step
    angular_impulse = np.zeros(3)
    for _ in range(3000):
        solver.step(state, dt)
        angular_impulse += state.mesh_torque(model)[0] * dt
    speed = np.linalg.norm(state.particle_qd.numpy()[0])
    # the torque reported on the paddle (about its axis) is what the particle's angular
    # momentum about that axis gained, with the sign reversed
    x, v, wp_ = (a.numpy()[0].astype(float) for a in (state.particle_q, state.particle_qd, state.particle_omega))
    mass = model.particle_mass[0]
    spin = 0.4 * mass * R * R * wp_
    momentum = mass * np.cross(x, v) + spin
    assert np.abs(momentum[2]) > 0
    np.testing.assert_allclose(angular_impulse, -momentum, atol=2e-3 * np.abs(momentum).max())
    # the contact point sits at r - (R) from the axis along the face; the particle's centre is at r
    assert speed == pytest.approx((1 + e) * w * r, rel=0.03)
    # pose: rotation angle equals w t exactly (quaternion about z)
    qx, qy, qz, qw = state.mesh_transform.numpy()[0][3:]
    assert 2 * math.atan2(qz, qw) == pytest.approx(w * (state.time - dt), abs=1e-5)


def test_piecewise_motion_entry_then_travel(device):
    """Entry downwards, then forward travel: the pose integrates each segment exactly."""
    b = wd.ModelBuilder(gravity=(0, 0, 0))
    b.add_material(soft_material())
    b.add_particle((5.0, 5.0, 5.0), R, "soil")
    v, f = box_mesh((0, 0, 0), (0.01, 0.01, 0.01))
    b.add_mesh(v, f, "soil", position=(0, 0, 0.1),
               motion=[wd.MotionSegment(0.0, (0, 0, -0.05)), wd.MotionSegment(1.0, (1.0, 0, 0))])
    model = b.finalize(device)
    state, solver = model.state(), wd.Solver(model, max_rayleigh_fraction=1.0)
    dt = 1.0e-3
    while state.time < 1.5 - 1e-9:
        solver.step(state, dt)
    solver.step(state, dt)  # kinematics are evaluated at the start of a step (t = 1.5 s)
    x = state.mesh_transform.numpy()[0][:3]
    np.testing.assert_allclose(x, [0.5, 0.0, 0.05], atol=1e-5)
    np.testing.assert_allclose(state.mesh_linear_velocity.numpy()[0], [1.0, 0, 0])
