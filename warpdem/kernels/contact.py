"""The single pair loop: every contact force of a particle, gathered by one thread.

One thread per particle visits the entries of its contact list (particles and boundaries, see
:mod:`warpdem.kernels.broadphase`) and calls
:func:`~warpdem.kernels.contact_laws.make_evaluate_contact`'s dispatcher with the law of the
material pair. The
particle's force and torque are written once (no float atomics on particles). Boundary reactions
are summed with atomics spread over ``REACTION_BUCKETS`` partial sums per boundary (a floor
touched by every bottom particle would otherwise serialise on one address), then reduced by
:func:`sum_boundary_reactions`.

Pair kinematics come from :func:`~warpdem.kernels.contact_laws.pair_geometry`, symmetric in
i and j: pair forces are equal and opposite to the last bit, which conserves linear momentum
exactly and angular momentum to rounding.
"""
import warp as wp

from .broadphase import entry_active, entry_partner, make_entry
from .contact_laws import ContactHistory, ContactResult, PairParams, contact_active, make_evaluate_contact, pair_geometry

# partial sums per boundary for its reaction force and torque
REACTION_BUCKETS = wp.constant(64)


@wp.func
def effective(a_inv: float, b_inv: float) -> float:
    """1/(1/a + 1/b) from inverses (0 inverse = infinite mass or inertia)."""
    s = a_inv + b_inv
    if s > 0.0:
        return 1.0 / s
    return 0.0


def make_contact_kernel(laws: frozenset[int], has_meshes: bool, pairs_once: bool):
    """The contact kernel for a model whose pairs use ``laws`` (law ids) and that has tool
    meshes or not: code the model cannot reach is left out (see make_evaluate_contact).

    ``pairs_once`` (for the CPU, where Warp runs a launch on one thread, so nothing races):
    each particle pair is evaluated once, by its lower index, which also writes the partner's
    equal and opposite force and torque; ``particle_f`` and ``particle_torque`` must then be
    zero before the launch and are accumulated. Otherwise (GPU) every thread gathers all its
    pairs and writes only its own particle: each pair is evaluated twice, without atomics."""
    evaluate_contact = make_evaluate_contact(laws)

    @wp.func
    def boundary_contact(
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
        history: ContactHistory,
        bucket: int,
        reaction_force: wp.array(dtype=wp.vec3),
        reaction_torque: wp.array(dtype=wp.vec3),
        dt: float,
    ) -> ContactResult:
        """Contact of a particle with a boundary moving rigidly about ``wall_reference``.

        Returns the law's result with ``torque`` replaced by the whole torque on the particle about
        its centre; the reaction is summed into the boundary's force and its torque about
        ``wall_reference``."""
        lever = -(r_i - 0.5 * overlap) * normal
        contact_point = x_i + lever
        v_wall = wall_linear_velocity + wp.cross(wall_angular_velocity, contact_point - wall_reference)
        v_rel = v_i + wp.cross(w_i, lever) - v_wall
        res = evaluate_contact(p, overlap, normal, v_rel, w_i - wall_angular_velocity, r_i, mass_i, inertia_i, history, dt)
        slot = wall * REACTION_BUCKETS + bucket
        wp.atomic_sub(reaction_force, slot, res.force)
        wp.atomic_sub(reaction_torque, slot, wp.cross(contact_point - wall_reference, res.force) + res.torque)
        res.torque = wp.cross(lever, res.force) + res.torque
        return res


    @wp.kernel(module="unique")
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
        # contact list (state)
        max_contacts: int,
        contact_count: wp.array(dtype=wp.int32),
        contact: wp.array(dtype=wp.int32),
        contact_history: wp.array(dtype=ContactHistory),
        # planes (model): boundary ids 0 .. num_planes-1
        plane_point: wp.array(dtype=wp.vec3),
        plane_normal: wp.array(dtype=wp.vec3),
        plane_material: wp.array(dtype=wp.int32),
        # meshes: boundary ids num_planes .. num_planes+num_meshes-1
        mesh_id: wp.array(dtype=wp.uint64),
        mesh_material: wp.array(dtype=wp.int32),
        tension_range: float,
        mesh_transform: wp.array(dtype=wp.transform),
        mesh_linear_velocity: wp.array(dtype=wp.vec3),
        mesh_angular_velocity: wp.array(dtype=wp.vec3),
        dt: float,
        # outputs
        particle_f: wp.array(dtype=wp.vec3),
        particle_torque: wp.array(dtype=wp.vec3),
        reaction_force: wp.array(dtype=wp.vec3),
        reaction_torque: wp.array(dtype=wp.vec3),
    ):
        i = wp.tid()
        n = particle_q.shape[0]
        x_i = particle_q[i]
        v_i = particle_qd[i]
        w_i = particle_omega[i]
        r_i = particle_radius[i]
        inv_m_i = particle_inv_mass[i]
        inv_I_i = particle_inv_inertia[i]
        mat_i = particle_material[i]
        num_planes = plane_point.shape[0]
        bucket = i % REACTION_BUCKETS
        f = wp.vec3(0.0)
        t = wp.vec3(0.0)

        for k in range(wp.min(contact_count[i], max_contacts)):
            slot = k * n + i
            e = contact[slot]
            partner = entry_partner(e)
            was_active = entry_active(e)
            history = ContactHistory()
            res = ContactResult()
            touched = False
            if partner < n:
                j = partner
                if wp.static(pairs_once):
                    if j < i:
                        continue  # evaluated by j
                x_j = particle_q[j]
                r_j = particle_radius[j]
                dist_sq = wp.length_sq(x_i - x_j)
                if (dist_sq < (r_i + r_j) * (r_i + r_j) or was_active) and dist_sq > 0.0:
                    if was_active:
                        history = contact_history[slot]
                    g = pair_geometry(x_i, v_i, w_i, r_i, x_j, particle_qd[j], particle_omega[j], r_j)
                    p = pair_params[mat_i * num_materials + particle_material[j]]
                    # between two kinematic particles m* = 0: no damping, but the force is still reported
                    res = evaluate_contact(
                        p, g.overlap, g.normal, g.v_rel, w_i - particle_omega[j], r_i * r_j / (r_i + r_j),
                        effective(inv_m_i, particle_inv_mass[j]), effective(inv_I_i, particle_inv_inertia[j]),
                        history, dt,
                    )
                    if wp.static(pairs_once):
                        lever_j = (r_j - 0.5 * g.overlap) * g.normal
                        particle_f[j] = particle_f[j] - res.force
                        particle_torque[j] = particle_torque[j] - wp.cross(lever_j, res.force) - res.torque
                    res.torque = wp.cross(g.lever, res.force) + res.torque
                    touched = True
            else:
                b = partner - n
                overlap = float(0.0)
                normal = wp.vec3(0.0, 0.0, 1.0)
                v_wall = wp.vec3(0.0)
                w_wall = wp.vec3(0.0)
                reference = wp.vec3(0.0)
                material = int(0)
                if b < num_planes:
                    normal = plane_normal[b]
                    reference = plane_point[b]
                    overlap = r_i - wp.dot(x_i - reference, normal)
                    material = plane_material[b]
                elif wp.static(has_meshes):
                    m = b - num_planes
                    X = mesh_transform[m]
                    reference = wp.transform_get_translation(X)
                    v_wall = mesh_linear_velocity[m]
                    w_wall = mesh_angular_velocity[m]
                    material = mesh_material[m]
                    reach = r_i + tension_range  # cohesive contacts hold beyond touching
                    overlap = -reach  # nothing within reach: any contact ends
                    x_local = wp.transform_point(wp.transform_inverse(X), x_i)
                    query = wp.mesh_query_point_sign_normal(mesh_id[m], x_local, reach)
                    if query.result:
                        gap = x_local - wp.mesh_eval_position(mesh_id[m], query.face, query.u, query.v)
                        dist = wp.length(gap)
                        if dist > 0.0:
                            # inside a watertight tool the centre has passed the surface: push it back out
                            if query.sign < 0.0:
                                normal = wp.transform_vector(X, -gap / dist)
                                overlap = r_i + dist
                            else:
                                normal = wp.transform_vector(X, gap / dist)
                                overlap = r_i - dist
                if overlap > 0.0 or was_active:
                    if was_active:
                        history = contact_history[slot]
                    p = pair_params[mat_i * num_materials + material]
                    res = boundary_contact(
                        b, overlap, normal, v_wall, w_wall, reference, p, x_i, v_i, w_i, r_i,
                        1.0 / inv_m_i, 1.0 / inv_I_i, history, bucket, reaction_force, reaction_torque, dt,
                    )
                    touched = True
            if touched:
                f = f + res.force
                t = t + res.torque
                now_active = contact_active(res.history)
                if now_active:
                    contact_history[slot] = res.history
                if now_active != was_active:
                    contact[slot] = make_entry(partner, now_active)

        if wp.static(pairs_once):
            particle_f[i] = particle_f[i] + f
            particle_torque[i] = particle_torque[i] + t
        else:
            particle_f[i] = f
            particle_torque[i] = t

    return compute_contact_forces


_kernels: dict = {}


def contact_kernel(laws: frozenset[int], has_meshes: bool, pairs_once: bool):
    """The (cached) contact kernel of :func:`make_contact_kernel`."""
    key = (frozenset(laws), bool(has_meshes), bool(pairs_once))
    if key not in _kernels:
        _kernels[key] = make_contact_kernel(*key)
    return _kernels[key]


@wp.kernel
def sum_boundary_reactions(
    reaction_force: wp.array(dtype=wp.vec3),
    reaction_torque: wp.array(dtype=wp.vec3),
    boundary_force: wp.array(dtype=wp.vec3),
    boundary_torque: wp.array(dtype=wp.vec3),
):
    """Force and torque on each boundary: the sum of its partial sums (which are cleared)."""
    b = wp.tid()
    f = wp.vec3(0.0)
    t = wp.vec3(0.0)
    for k in range(REACTION_BUCKETS):
        s = b * REACTION_BUCKETS + k
        f = f + reaction_force[s]
        t = t + reaction_torque[s]
        reaction_force[s] = wp.vec3(0.0)
        reaction_torque[s] = wp.vec3(0.0)
    boundary_force[b] = f
    boundary_torque[b] = t
