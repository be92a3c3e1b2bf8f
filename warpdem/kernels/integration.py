"""Time integration, boundary kinematics, the run monitor and the device-side clock."""
import warp as wp

from .broadphase import has_moved
from .packed import centre, load_vec4, store_vec4


@wp.func
def monitor_particle(
    i: int,
    x: wp.vec3,
    v: wp.vec3,
    w: wp.vec3,
    reference: wp.vec3,
    rebuild_distance_sq: float,
    rebuild_request: int,
    need_rebuild: wp.array(dtype=wp.int32),
    first_non_finite: wp.array(dtype=wp.int32),
):
    """Ask for a list rebuild (``rebuild_request``: of the movers or of all) once the particle
    has moved half the skin since its list was built; keep the lowest index of a particle whose
    state is not finite. Only those few threads write, so the many threads of a quiet bed never
    contend for one address."""
    if not (wp.isfinite(x) and wp.isfinite(v) and wp.isfinite(w)):
        wp.atomic_min(first_non_finite, 0, i)
    elif has_moved(x, reference, rebuild_distance_sq):
        wp.atomic_max(need_rebuild, 0, rebuild_request)


@wp.kernel
def integrate_particles(
    running: wp.array(dtype=wp.int32),
    particle_body: wp.array(dtype=wp.int32),
    particle_properties: wp.array(dtype=wp.vec4),
    gravity: wp.vec3,
    dt: float,
    particle_f: wp.array(dtype=wp.vec3),
    particle_torque: wp.array(dtype=wp.vec3),
    reference_q: wp.array(dtype=wp.vec3),
    rebuild_distance_sq: float,
    rebuild_request: int,
    velocity_factor: float,
    particle_sphere: wp.array(dtype=wp.vec4),
    particle_qd: wp.array(dtype=wp.vec3),
    particle_omega: wp.array(dtype=wp.vec3),
    need_rebuild: wp.array(dtype=wp.int32),
    first_non_finite: wp.array(dtype=wp.int32),
):
    """Symplectic (semi-implicit) Euler: v += a dt, then x += v dt; spheres spin freely; then
    the velocity and angular velocity are scaled by ``velocity_factor`` (the solver's velocity
    damping, 1 for none: after the position update, so x moves by the undamped step velocity);
    then :func:`monitor_particle`.

    Fixed (kinematic) particles, inverse mass 0, keep their velocity whatever the forces and the
    damping. Components of multi-sphere bodies are moved with their body instead."""
    if running[0] == 0:
        return  # the run has stopped: this step is not taken
    i = wp.tid()
    if particle_body[i] >= 0:
        return
    properties = load_vec4(particle_properties, i)
    inv_m = properties[1]
    v = particle_qd[i]
    w = particle_omega[i]
    if inv_m > 0.0:
        v = v + (particle_f[i] * inv_m + gravity) * dt
        w = w + particle_torque[i] * (properties[2] * dt)
    sphere = load_vec4(particle_sphere, i)
    x = centre(sphere) + v * dt
    store_vec4(particle_sphere, i, wp.vec4(x[0], x[1], x[2], sphere[3]))
    if inv_m > 0.0:
        particle_qd[i] = v * velocity_factor
        particle_omega[i] = w * velocity_factor
    monitor_particle(i, x, v, w, reference_q[i], rebuild_distance_sq, rebuild_request, need_rebuild, first_non_finite)


@wp.kernel
def zero_wrench(running: wp.array(dtype=wp.int32), particle_wrench: wp.array(dtype=wp.vec3)):
    """Clear the force and torque sums before a step's contacts add to them (not once the run has stopped)."""
    if running[0] == 0:
        return
    particle_wrench[wp.tid()] = wp.vec3(0.0)


@wp.kernel
def advance_clock(
    dt: wp.float64,
    time: wp.array(dtype=wp.float64),
    step_count: wp.array(dtype=wp.int32),
    first_non_finite: wp.array(dtype=wp.int32),
    particle_count: int,
    running: wp.array(dtype=wp.int32),
):
    """Advance the clock by dt (float64, as the host would add), count the step; stop on a non-finite state."""
    if running[0] == 0:
        return  # the run has stopped: this step is not taken
    time[0] = time[0] + dt
    step_count[0] = step_count[0] + 1
    if first_non_finite[0] < particle_count:
        running[0] = 0


@wp.struct
class RigidMotion:
    """Pose and velocity of a rigid boundary at one instant (float32, for the contact kernels)."""

    transform: wp.transform
    linear_velocity: wp.vec3  # m/s
    angular_velocity: wp.vec3  # rad/s, world frame


@wp.struct
class MeshPaths:
    """The prescribed motion of every mesh (static, built by the ModelBuilder): mesh m starts at
    ``initial_position[m]`` (m) and ``initial_rotation[m]`` and follows its segments
    ``segment_offset[m]`` .. ``segment_offset[m] + segment_count[m] - 1``. Segment k starts at
    ``segment_start[k]`` (s) and lasts until the next one; within it the mesh translates with
    ``segment_linear_velocity[k]`` (m/s) and rotates about its own origin with the world-frame
    ``segment_angular_velocity[k]`` (rad/s)."""

    initial_position: wp.array(dtype=wp.vec3d)
    initial_rotation: wp.array(dtype=wp.quatd)
    segment_offset: wp.array(dtype=wp.int32)
    segment_count: wp.array(dtype=wp.int32)
    segment_start: wp.array(dtype=wp.float64)
    segment_linear_velocity: wp.array(dtype=wp.vec3d)
    segment_angular_velocity: wp.array(dtype=wp.vec3d)


@wp.func
def rigid_motion(m: int, time: wp.float64, paths: MeshPaths) -> RigidMotion:
    """Pose and velocity at ``time`` (s) of mesh m moving along its path (:class:`MeshPaths`).

    The pose is integrated exactly in float64 from the start, so long runs do not accumulate
    drift; it is then rounded to float32 for the contact kernels.
    """
    pos = paths.initial_position[m]
    rot = paths.initial_rotation[m]
    v = wp.vec3d(0.0, 0.0, 0.0)
    w = wp.vec3d(0.0, 0.0, 0.0)
    first = paths.segment_offset[m]
    n = paths.segment_count[m]
    for k in range(n):
        s = first + k
        t0 = paths.segment_start[s]
        if time >= t0:
            t1 = time
            if k + 1 < n:
                t1 = wp.min(time, paths.segment_start[s + 1])
            v = paths.segment_linear_velocity[s]
            w = paths.segment_angular_velocity[s]
            duration = t1 - t0
            pos = pos + v * duration
            w_mag = wp.length(w)
            if w_mag > wp.float64(0.0):
                rot = wp.normalize(wp.quat_from_axis_angle(w / w_mag, w_mag * duration) * rot)
    out = RigidMotion()
    out.transform = wp.transform(
        wp.vec3(float(pos[0]), float(pos[1]), float(pos[2])),
        wp.quat(float(rot[0]), float(rot[1]), float(rot[2]), float(rot[3])),
    )
    out.linear_velocity = wp.vec3(float(v[0]), float(v[1]), float(v[2]))
    out.angular_velocity = wp.vec3(float(w[0]), float(w[1]), float(w[2]))
    return out


@wp.kernel
def boundary_kinematics(
    clock: wp.array(dtype=wp.float64),
    paths: MeshPaths,
    transform: wp.array(dtype=wp.transform),
    linear_velocity: wp.array(dtype=wp.vec3),
    angular_velocity: wp.array(dtype=wp.vec3),
):
    """Pose and velocity of every mesh at ``clock[0]`` (s): :func:`rigid_motion`."""
    m = wp.tid()
    motion = rigid_motion(m, clock[0], paths)
    transform[m] = motion.transform
    linear_velocity[m] = motion.linear_velocity
    angular_velocity[m] = motion.angular_velocity


@wp.kernel
def move_tools(
    clock: wp.array(dtype=wp.float64),
    paths: MeshPaths,
    reference_transform: wp.array(dtype=wp.transform),
    mesh_radius: wp.array(dtype=float),
    relist_distance: float,
    transform: wp.array(dtype=wp.transform),
    linear_velocity: wp.array(dtype=wp.vec3),
    angular_velocity: wp.array(dtype=wp.vec3),
    need_mesh_relist: wp.array(dtype=wp.int32),
):
    """The meshes' pose and velocity at the start of a step (as :func:`boundary_kinematics`),
    and a mesh relist asked for once any point of a mesh may have moved ``relist_distance``
    (half the skin) since the meshes were last listed: |dp| + 2 sin(theta/2) r_max bounds the
    displacement of every point within r_max of the mesh origin after a translation dp and a
    rotation by theta."""
    m = wp.tid()
    motion = rigid_motion(m, clock[0], paths)
    transform[m] = motion.transform
    linear_velocity[m] = motion.linear_velocity
    angular_velocity[m] = motion.angular_velocity
    X = motion.transform
    R = reference_transform[m]
    c = wp.abs(wp.dot(wp.transform_get_rotation(X), wp.transform_get_rotation(R)))
    chord = 2.0 * wp.sqrt(wp.max(1.0 - c * c, 0.0))
    moved = wp.length(wp.transform_get_translation(X) - wp.transform_get_translation(R)) + chord * mesh_radius[m]
    if moved > relist_distance:
        need_mesh_relist[0] = 1


@wp.kernel
def list_updates_wanted(
    need_rebuild: wp.array(dtype=wp.int32),
    need_mesh_relist: wp.array(dtype=wp.int32),
    running: wp.array(dtype=wp.int32),
    do_rebuild: wp.array(dtype=wp.int32),
    do_mesh_relist: wp.array(dtype=wp.int32),
):
    """The conditions of the graph's list-update nodes while the run goes on: a rebuild (of the
    movers or of all) if one is asked for, else a mesh relist if one is -- a rebuild lists the
    meshes too. Conditional nodes run on any nonzero value, so the relist's condition is 0 or 1
    whatever rebuild is asked for."""
    do_rebuild[0] = need_rebuild[0] * running[0]
    do_mesh_relist[0] = need_mesh_relist[0] * running[0] * wp.where(need_rebuild[0] == 0, 1, 0)
