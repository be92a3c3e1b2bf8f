"""The single pair loop: every contact force of a particle, gathered by one thread.

One thread per particle visits its neighbour slots, then the planes, then the meshes, and calls
:func:`~warpdem.kernels.contact_laws.evaluate_contact` with the law of the material pair. The
particle's force and torque are written once (no float atomics on particles); boundary reaction
forces are atomically summed per boundary (few threads touch a boundary at once).

Pair kinematics come from :func:`~warpdem.kernels.contact_laws.pair_geometry`, symmetric in
i and j: pair forces are equal and opposite to the last bit, which conserves linear momentum
exactly and angular momentum to rounding.
"""
import warp as wp

from .contact_laws import ContactHistory, PairParams, evaluate_contact, pair_geometry


@wp.func
def effective(a_inv: float, b_inv: float) -> float:
    """1/(1/a + 1/b) from inverses (0 inverse = infinite mass or inertia)."""
    s = a_inv + b_inv
    if s > 0.0:
        return 1.0 / s
    return 0.0


@wp.func
def find_wall_slot(wall_id: wp.array(dtype=wp.int32), base: int, slots: int, wall: int) -> int:
    """Slot of ``wall`` among this particle's wall slots, else a free one, else -1."""
    free = int(-1)
    for s in range(slots):
        w = wall_id[base + s]
        if w == wall:
            return base + s
        if w < 0 and free < 0:
            free = base + s
    return free


@wp.func
def wall_contact(
    i: int,
    wall: int,
    overlap: float,
    normal: wp.vec3,
    wall_linear_velocity: wp.vec3,
    wall_angular_velocity: wp.vec3,
    wall_reference: wp.vec3,
    p: PairParams,
    x_i: wp.vec3,
    v_i: wp.vec3,
    w_i: wp.vec3,
    r_i: float,
    mass_i: float,
    inertia_i: float,
    wall_slots: int,
    wall_id: wp.array(dtype=wp.int32),
    wall_history: wp.array(dtype=ContactHistory),
    boundary_force: wp.array(dtype=wp.vec3),
    boundary_torque: wp.array(dtype=wp.vec3),
    dt: float,
) -> wp.spatial_vector:
    """Contact of particle i with a boundary moving rigidly about ``wall_reference``.

    Returns (force, torque) on the particle; the reaction is summed into the boundary's force
    and its torque about ``wall_reference``.
    """
    base = i * wall_slots
    slot = find_wall_slot(wall_id, base, wall_slots, wall)
    history = ContactHistory()
    if slot >= 0:
        if wall_id[slot] == wall:
            history = wall_history[slot]
    if overlap <= 0.0 and history.active == 0:
        if slot >= 0:
            if wall_id[slot] == wall:
                wall_id[slot] = -1
                wall_history[slot] = ContactHistory()
        return wp.spatial_vector()
    lever = -(r_i - 0.5 * overlap) * normal
    contact_point = x_i + lever
    v_wall = wall_linear_velocity + wp.cross(wall_angular_velocity, contact_point - wall_reference)
    v_rel = v_i + wp.cross(w_i, lever) - v_wall
    res = evaluate_contact(
        p, overlap, normal, v_rel, w_i - wall_angular_velocity, r_i, mass_i, inertia_i, history, dt
    )
    if slot >= 0:
        if res.history.active != 0:
            wall_id[slot] = wall
            wall_history[slot] = res.history
        else:
            wall_id[slot] = -1
            wall_history[slot] = ContactHistory()
    torque = wp.cross(lever, res.force) + res.torque
    wp.atomic_sub(boundary_force, wall, res.force)
    wp.atomic_sub(boundary_torque, wall, wp.cross(contact_point - wall_reference, res.force) + res.torque)
    return wp.spatial_vector(res.force, torque)


@wp.kernel
def compute_contact_forces(
    # particles (model)
    particle_radius: wp.array(dtype=float),
    particle_inv_mass: wp.array(dtype=float),
    particle_inv_inertia: wp.array(dtype=float),
    particle_material: wp.array(dtype=wp.int32),
    pair_params: wp.array(dtype=PairParams),
    num_materials: int,
    # particles (state)
    particle_q: wp.array(dtype=wp.vec3),
    particle_qd: wp.array(dtype=wp.vec3),
    particle_omega: wp.array(dtype=wp.vec3),
    # particle-particle contacts (state)
    max_neighbors: int,
    neighbor_count: wp.array(dtype=wp.int32),
    neighbor: wp.array(dtype=wp.int32),
    contact_history: wp.array(dtype=ContactHistory),
    # planes (model): wall ids 0 .. num_planes-1
    plane_point: wp.array(dtype=wp.vec3),
    plane_normal: wp.array(dtype=wp.vec3),
    plane_material: wp.array(dtype=wp.int32),
    # meshes: wall ids num_planes .. num_planes+num_meshes-1
    mesh_id: wp.array(dtype=wp.uint64),
    mesh_material: wp.array(dtype=wp.int32),
    mesh_lower: wp.array(dtype=wp.vec3),
    mesh_upper: wp.array(dtype=wp.vec3),
    tension_range: float,
    mesh_transform: wp.array(dtype=wp.transform),
    mesh_linear_velocity: wp.array(dtype=wp.vec3),
    mesh_angular_velocity: wp.array(dtype=wp.vec3),
    # boundary contacts (state)
    wall_slots: int,
    wall_id: wp.array(dtype=wp.int32),
    wall_history: wp.array(dtype=ContactHistory),
    dt: float,
    # outputs
    particle_f: wp.array(dtype=wp.vec3),
    particle_torque: wp.array(dtype=wp.vec3),
    boundary_force: wp.array(dtype=wp.vec3),
    boundary_torque: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    x_i = particle_q[i]
    v_i = particle_qd[i]
    w_i = particle_omega[i]
    r_i = particle_radius[i]
    inv_m_i = particle_inv_mass[i]
    inv_I_i = particle_inv_inertia[i]
    mat_i = particle_material[i]
    f = wp.vec3(0.0)
    t = wp.vec3(0.0)

    count = wp.min(neighbor_count[i], max_neighbors)
    for k in range(count):
        slot = i * max_neighbors + k
        j = neighbor[slot]
        history = contact_history[slot]
        x_j = particle_q[j]
        r_j = particle_radius[j]
        dist = wp.length(x_i - x_j)
        overlap = r_i + r_j - dist
        if (overlap > 0.0 or history.active != 0) and dist > 0.0:
            g = pair_geometry(x_i, v_i, w_i, r_i, x_j, particle_qd[j], particle_omega[j], r_j)
            p = pair_params[mat_i * num_materials + particle_material[j]]
            # between two kinematic particles m* = 0: no damping, but the force is still reported
            res = evaluate_contact(
                p,
                g.overlap,
                g.normal,
                g.v_rel,
                w_i - particle_omega[j],
                r_i * r_j / (r_i + r_j),
                effective(inv_m_i, particle_inv_mass[j]),
                effective(inv_I_i, particle_inv_inertia[j]),
                history,
                dt,
            )
            f = f + res.force
            t = t + wp.cross(g.lever, res.force) + res.torque
            history = res.history
        else:
            history = ContactHistory()
        contact_history[slot] = history

    if inv_m_i > 0.0:
        mass_i = 1.0 / inv_m_i
        inertia_i = 1.0 / inv_I_i
        num_planes = plane_point.shape[0]
        for w in range(num_planes):
            n = plane_normal[w]
            overlap = r_i - wp.dot(x_i - plane_point[w], n)
            p = pair_params[mat_i * num_materials + plane_material[w]]
            ft = wall_contact(
                i, w, overlap, n, wp.vec3(0.0), wp.vec3(0.0), plane_point[w], p,
                x_i, v_i, w_i, r_i, mass_i, inertia_i,
                wall_slots, wall_id, wall_history, boundary_force, boundary_torque, dt,
            )
            f = f + wp.spatial_top(ft)
            t = t + wp.spatial_bottom(ft)

        for m in range(mesh_id.shape[0]):
            X = mesh_transform[m]
            x_local = wp.transform_point(wp.transform_inverse(X), x_i)
            overlap = float(0.0)
            n = wp.vec3(0.0, 0.0, 1.0)
            # cheap bounding-box rejection first: most particles are nowhere near the tool
            reach = r_i + tension_range  # cohesive contacts hold beyond touching
            lo = mesh_lower[m] - wp.vec3(reach)
            hi = mesh_upper[m] + wp.vec3(reach)
            near = x_local[0] > lo[0] and x_local[1] > lo[1] and x_local[2] > lo[2]
            near = near and x_local[0] < hi[0] and x_local[1] < hi[1] and x_local[2] < hi[2]
            if near:
                query = wp.mesh_query_point_sign_normal(mesh_id[m], x_local, reach)
                if query.result:
                    closest = wp.mesh_eval_position(mesh_id[m], query.face, query.u, query.v)
                    gap = x_local - closest
                    dist = wp.length(gap)
                    if dist > 0.0:
                        # inside a watertight tool the centre has passed the surface: push it back out
                        if query.sign < 0.0:
                            n = wp.transform_vector(X, -gap / dist)
                            overlap = r_i + dist
                        else:
                            n = wp.transform_vector(X, gap / dist)
                            overlap = r_i - dist
            p = pair_params[mat_i * num_materials + mesh_material[m]]
            ft = wall_contact(
                i, num_planes + m, overlap, n, mesh_linear_velocity[m], mesh_angular_velocity[m],
                wp.transform_get_translation(X), p,
                x_i, v_i, w_i, r_i, mass_i, inertia_i,
                wall_slots, wall_id, wall_history, boundary_force, boundary_torque, dt,
            )
            f = f + wp.spatial_top(ft)
            t = t + wp.spatial_bottom(ft)

    particle_f[i] = f
    particle_torque[i] = t
