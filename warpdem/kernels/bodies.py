"""Rigid multi-sphere bodies: component forces summed to the body, body integration, and the
component spheres placed back on the moved body.

A body's components are contiguous particles; the contact loop treats them as spheres (pairs of
one body are never listed). Rotation uses the angular momentum L (world frame) as the state
variable: a torque kick L += T dt, then the free rotation by the symplectic splitting of
Dullweber, Leimkuhler & McLachlan (1997) -- rotations about the principal axes x, y, z, y, x by
the angles (L_body,k / I_k) h with h = dt/2, dt/2, dt, dt/2, dt/2 -- which keeps L exactly and the
kinetic energy of a free tumbling body bounded without drift.
"""
import warp as wp

from .integration import monitor_particle


@wp.kernel
def accumulate_body_wrench(
    running: wp.array(dtype=wp.int32),
    body_first: wp.array(dtype=wp.int32),
    body_components: wp.array(dtype=wp.int32),
    body_q: wp.array(dtype=wp.vec3),
    particle_q: wp.array(dtype=wp.vec3),
    particle_f: wp.array(dtype=wp.vec3),
    particle_torque: wp.array(dtype=wp.vec3),
    body_f: wp.array(dtype=wp.vec3),
    body_torque: wp.array(dtype=wp.vec3),
):
    """Force (N) and torque about the centre of mass (N m) of each body from its components."""
    if running[0] == 0:
        return  # the run has stopped: this step is not taken
    b = wp.tid()
    x = body_q[b]
    f = wp.vec3(0.0)
    t = wp.vec3(0.0)
    first = body_first[b]
    for k in range(body_components[b]):
        c = first + k
        fc = particle_f[c]
        f = f + fc
        t = t + wp.cross(particle_q[c] - x, fc) + particle_torque[c]
    body_f[b] = f
    body_torque[b] = t


@wp.func
def _rotate_about_body_axis(q: wp.quat, angular_momentum: wp.vec3, inv_inertia: wp.vec3, axis: int,
                            h: float) -> wp.quat:
    """Rotate q about its body axis ``axis`` (0, 1, 2 = x, y, z) by the angle (L_body / I) h (rad),
    with L the angular momentum (kg m^2/s, world frame), 1/I the inverse principal inertia
    (1/(kg m^2)) and h the time (s) of this part of the splitting."""
    lb = wp.quat_rotate_inv(q, angular_momentum)
    e = wp.vec3(0.0)
    e[axis] = 1.0
    return wp.normalize(q * wp.quat_from_axis_angle(e, lb[axis] * inv_inertia[axis] * h))


@wp.kernel
def integrate_bodies(
    running: wp.array(dtype=wp.int32),
    body_inv_mass: wp.array(dtype=float),
    body_inv_inertia: wp.array(dtype=wp.vec3),
    gravity: wp.vec3,
    dt: float,
    velocity_factor: float,
    body_f: wp.array(dtype=wp.vec3),
    body_torque: wp.array(dtype=wp.vec3),
    body_q: wp.array(dtype=wp.vec3),
    body_rot: wp.array(dtype=wp.quat),
    body_qd: wp.array(dtype=wp.vec3),
    body_angular_momentum: wp.array(dtype=wp.vec3),
    body_omega: wp.array(dtype=wp.vec3),
):
    """Advance each body by dt (s): velocity (m/s) by force (N) and gravity (m/s^2), position
    (m), then angular momentum (kg m^2/s) by the torque kick and orientation by the splitting of
    the module docstring; then velocity and angular momentum are scaled by ``velocity_factor``
    (the solver's velocity damping, 1 for none: after the pose update, as for free spheres);
    the angular velocity (rad/s, world frame) follows from both."""
    if running[0] == 0:
        return  # the run has stopped: this step is not taken
    b = wp.tid()
    v = body_qd[b] + (body_f[b] * body_inv_mass[b] + gravity) * dt
    body_q[b] = body_q[b] + v * dt
    body_qd[b] = v * velocity_factor
    L = body_angular_momentum[b] + body_torque[b] * dt
    inv_i = body_inv_inertia[b]
    q = body_rot[b]
    q = _rotate_about_body_axis(q, L, inv_i, 0, 0.5 * dt)
    q = _rotate_about_body_axis(q, L, inv_i, 1, 0.5 * dt)
    q = _rotate_about_body_axis(q, L, inv_i, 2, dt)
    q = _rotate_about_body_axis(q, L, inv_i, 1, 0.5 * dt)
    q = _rotate_about_body_axis(q, L, inv_i, 0, 0.5 * dt)
    body_rot[b] = q
    L = L * velocity_factor
    body_angular_momentum[b] = L
    lb = wp.quat_rotate_inv(q, L)
    body_omega[b] = wp.quat_rotate(q, wp.cw_mul(lb, inv_i))


@wp.kernel
def place_components(
    running: wp.array(dtype=wp.int32),
    particle_body: wp.array(dtype=wp.int32),
    particle_offset: wp.array(dtype=wp.vec3),
    body_q: wp.array(dtype=wp.vec3),
    body_rot: wp.array(dtype=wp.quat),
    body_qd: wp.array(dtype=wp.vec3),
    body_omega: wp.array(dtype=wp.vec3),
    reference_q: wp.array(dtype=wp.vec3),
    rebuild_distance_sq: float,
    rebuild_request: int,
    particle_q: wp.array(dtype=wp.vec3),
    particle_qd: wp.array(dtype=wp.vec3),
    particle_omega: wp.array(dtype=wp.vec3),
    need_rebuild: wp.array(dtype=wp.int32),
    first_non_finite: wp.array(dtype=wp.int32),
):
    """Component spheres follow their body: x = x_b + R p, v = v_b + w x (R p), w = w_b; then
    the run monitor as for free spheres."""
    if running[0] == 0:
        return  # the run has stopped: this step is not taken
    i = wp.tid()
    b = particle_body[i]
    if b < 0:
        return
    r = wp.quat_rotate(body_rot[b], particle_offset[i])
    w = body_omega[b]
    x = body_q[b] + r
    v = body_qd[b] + wp.cross(w, r)
    particle_q[i] = x
    particle_qd[i] = v
    particle_omega[i] = w
    monitor_particle(i, x, v, w, reference_q[i], rebuild_distance_sq, rebuild_request, need_rebuild, first_non_finite)
