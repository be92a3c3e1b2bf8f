"""Time integration, boundary kinematics and the per-step run monitor."""
import warp as wp


@wp.kernel
def integrate_particles(
    particle_body: wp.array(dtype=wp.int32),
    particle_inv_mass: wp.array(dtype=float),
    particle_inv_inertia: wp.array(dtype=float),
    gravity: wp.vec3,
    dt: float,
    particle_f: wp.array(dtype=wp.vec3),
    particle_torque: wp.array(dtype=wp.vec3),
    particle_q: wp.array(dtype=wp.vec3),
    particle_qd: wp.array(dtype=wp.vec3),
    particle_omega: wp.array(dtype=wp.vec3),
):
    """Symplectic (semi-implicit) Euler: v += a dt, then x += v dt; spheres spin freely.

    Fixed (kinematic) particles, inverse mass 0, keep their velocity whatever the forces.
    Components of multi-sphere bodies are moved with their body instead."""
    i = wp.tid()
    if particle_body[i] >= 0:
        return
    inv_m = particle_inv_mass[i]
    if inv_m == 0.0:
        particle_q[i] = particle_q[i] + particle_qd[i] * dt
        return
    v = particle_qd[i] + (particle_f[i] * inv_m + gravity) * dt
    particle_qd[i] = v
    particle_q[i] = particle_q[i] + v * dt
    particle_omega[i] = particle_omega[i] + particle_torque[i] * (particle_inv_inertia[i] * dt)


@wp.kernel
def step_monitor(
    particle_q: wp.array(dtype=wp.vec3),
    particle_qd: wp.array(dtype=wp.vec3),
    particle_omega: wp.array(dtype=wp.vec3),
    reference_q: wp.array(dtype=wp.vec3),
    max_displacement_sq: wp.array(dtype=float),
    first_non_finite: wp.array(dtype=wp.int32),
):
    """Largest squared displacement since the last list build, and the lowest particle index
    whose position, velocity or angular velocity is not finite (atomic max / min)."""
    i = wp.tid()
    q = particle_q[i]
    finite = wp.isfinite(q) and wp.isfinite(particle_qd[i]) and wp.isfinite(particle_omega[i])
    if not finite:
        wp.atomic_min(first_non_finite, 0, i)
        return
    wp.atomic_max(max_displacement_sq, 0, wp.length_sq(q - reference_q[i]))


@wp.kernel
def boundary_kinematics(
    time: wp.float64,
    initial_position: wp.array(dtype=wp.vec3d),
    initial_rotation: wp.array(dtype=wp.quatd),
    segment_offset: wp.array(dtype=wp.int32),
    segment_count: wp.array(dtype=wp.int32),
    segment_start: wp.array(dtype=wp.float64),
    segment_linear_velocity: wp.array(dtype=wp.vec3d),
    segment_angular_velocity: wp.array(dtype=wp.vec3d),
    transform: wp.array(dtype=wp.transform),
    linear_velocity: wp.array(dtype=wp.vec3),
    angular_velocity: wp.array(dtype=wp.vec3),
):
    """Pose and velocity at ``time`` of a body moving with piecewise-constant velocities.

    Segment k starts at ``segment_start[k]`` (s) and lasts until the next one; within it the body
    translates with v_k (m/s) and rotates about its own origin with the world-frame angular
    velocity w_k (rad/s). The pose is integrated exactly in float64 from the start, so long runs
    do not accumulate drift; it is then rounded to float32 for the contact kernels.
    """
    m = wp.tid()
    pos = initial_position[m]
    rot = initial_rotation[m]
    v = wp.vec3d(0.0, 0.0, 0.0)
    w = wp.vec3d(0.0, 0.0, 0.0)
    first = segment_offset[m]
    n = segment_count[m]
    for k in range(n):
        s = first + k
        t0 = segment_start[s]
        if time >= t0:
            t1 = time
            if k + 1 < n:
                t1 = wp.min(time, segment_start[s + 1])
            v = segment_linear_velocity[s]
            w = segment_angular_velocity[s]
            duration = t1 - t0
            pos = pos + v * duration
            w_mag = wp.length(w)
            if w_mag > wp.float64(0.0):
                rot = wp.normalize(wp.quat_from_axis_angle(w / w_mag, w_mag * duration) * rot)
    transform[m] = wp.transform(
        wp.vec3(float(pos[0]), float(pos[1]), float(pos[2])),
        wp.quat(float(rot[0]), float(rot[1]), float(rot[2]), float(rot[3])),
    )
    linear_velocity[m] = wp.vec3(float(v[0]), float(v[1]), float(v[2]))
    angular_velocity[m] = wp.vec3(float(w[0]), float(w[1]), float(w[2]))
