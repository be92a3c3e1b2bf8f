"""Bonded-particle model (Hertz-Mindlin with bonding, as in EDEM; Potyondy & Cundall 2004).

A bond is a cylinder of radius R_B joining two particles. Its force and moment grow
incrementally with the relative motion at the bond (normal and shear stiffness per unit area
S_n, S_t in N/m^3):

    dF_n = S_n A v_n dt (tension positive),  dF_t = -S_t A v_t dt,
    dM_n = -S_t J w_n dt,                    dM_t = -S_n (J/2) w_t dt,
    A = pi R_B^2,  J = pi R_B^4 / 2,

and it breaks for good once sigma = F_n/A + |M_t| R_B/(J/2) >= sigma_c or
tau = |F_t|/A + |M_n| R_B/J >= tau_c. Bonds are a persistent per-particle slot list, stored
slot-major (slot k of particle i at ``k * n + i``; each bond
appears in both particles' slots, written symmetrically like the contacts, so the two halves
stay exactly equal and opposite and break in the same step); contact forces act on top.
"""
import warp as wp

from .broadphase import contact_row, entry_partner, listed_count, row_slot
from .contact_laws import PairParams, pair_geometry, rotate_onto_tangent_plane


@wp.struct
class BondState:
    normal_force: wp.float32  # tension positive (N)
    tangential_force: wp.vec3  # on the owning particle (N)
    twisting_moment: wp.float32  # about the bond axis, on the owning particle (N m)
    bending_moment: wp.vec3  # on the owning particle (N m)
    broken: wp.int32


@wp.func
def add_bond(bond_count: wp.array(dtype=wp.int32), bond_partner: wp.array(dtype=wp.int32),
             bond_state: wp.array(dtype=BondState), max_bonds: int, n: int, i: int, j: int):
    """Give particle i a fresh bond with j in its next slot (if there is one)."""
    c = wp.atomic_add(bond_count, i, 1)
    if c < max_bonds:
        bond_partner[c * n + i] = j
        bond_state[c * n + i] = BondState()


@wp.kernel
def form_bonds(
    particle_q: wp.array(dtype=wp.vec3),
    particle_radius: wp.array(dtype=float),
    particle_material: wp.array(dtype=wp.int32),
    pair_params: wp.array(dtype=PairParams),
    num_materials: int,
    slice_start: wp.array(dtype=wp.int32),
    contact_spill: wp.array(dtype=wp.vec2i),
    contact_count: wp.array(dtype=wp.int32),
    contact: wp.array(dtype=wp.int32),
    gap: float,
    max_bonds: int,
    half_list: int,
    bond_count: wp.array(dtype=wp.int32),
    bond_partner: wp.array(dtype=wp.int32),
    bond_state: wp.array(dtype=BondState),
):
    """Bond every listed pair whose surface gap is at most ``gap`` (m) and whose material pair
    has a bond radius; both particles of a bond hold it. From a full list each particle writes
    its own bonds; from a half list (``half_list`` 1: each pair listed once, by one of its
    particles) the one that lists it writes both, counting with atomics (``bond_count`` zero before). The count
    is the true count (may exceed max_bonds: the caller grows)."""
    i = wp.tid()
    n = particle_q.shape[0]
    row = contact_row(slice_start, contact_spill, i)
    for k in range(listed_count(contact_count, row, i)):
        j = entry_partner(contact[row_slot(row, k)])
        if j >= n:
            continue  # a boundary
        p = pair_params[particle_material[i] * num_materials + particle_material[j]]
        if p.bond_radius > 0.0:
            if wp.length(particle_q[i] - particle_q[j]) <= particle_radius[i] + particle_radius[j] + gap:
                add_bond(bond_count, bond_partner, bond_state, max_bonds, n, i, j)
                if half_list != 0:
                    add_bond(bond_count, bond_partner, bond_state, max_bonds, n, j, i)


@wp.kernel
def compute_bond_forces(
    particle_q: wp.array(dtype=wp.vec3),
    particle_qd: wp.array(dtype=wp.vec3),
    particle_omega: wp.array(dtype=wp.vec3),
    particle_radius: wp.array(dtype=float),
    particle_material: wp.array(dtype=wp.int32),
    pair_params: wp.array(dtype=PairParams),
    num_materials: int,
    max_bonds: int,
    bond_count: wp.array(dtype=wp.int32),
    bond_partner: wp.array(dtype=wp.int32),
    bond_state: wp.array(dtype=BondState),
    dt: float,
    particle_f: wp.array(dtype=wp.vec3),
    particle_torque: wp.array(dtype=wp.vec3),
    broken_count: wp.array(dtype=wp.int32),
):
    """Add every intact bond's force and moment to its particle; break overstressed bonds."""
    i = wp.tid()
    n_bonds = wp.min(bond_count[i], max_bonds)
    if n_bonds == 0:
        return
    x_i = particle_q[i]
    v_i = particle_qd[i]
    w_i = particle_omega[i]
    r_i = particle_radius[i]
    f = wp.vec3(0.0)
    t = wp.vec3(0.0)
    num = particle_q.shape[0]
    for k in range(n_bonds):
        slot = k * num + i
        b = bond_state[slot]
        if b.broken != 0:
            continue
        j = bond_partner[slot]
        p = pair_params[particle_material[i] * num_materials + particle_material[j]]
        g = pair_geometry(x_i, v_i, w_i, r_i, particle_q[j], particle_qd[j], particle_omega[j], particle_radius[j])
        n = g.normal
        v_rel = g.v_rel
        w_rel = w_i - particle_omega[j]
        v_n = wp.dot(v_rel, n)
        w_n = wp.dot(w_rel, n)
        rb = p.bond_radius
        area = wp.pi * rb * rb
        polar = 0.5 * wp.pi * rb * rb * rb * rb
        b.normal_force = b.normal_force + p.bond_normal_stiffness * area * v_n * dt
        b.tangential_force = rotate_onto_tangent_plane(b.tangential_force, n) - (
            p.bond_shear_stiffness * area * dt
        ) * (v_rel - v_n * n)
        b.twisting_moment = b.twisting_moment - p.bond_shear_stiffness * polar * w_n * dt
        b.bending_moment = rotate_onto_tangent_plane(b.bending_moment, n) - (
            p.bond_normal_stiffness * 0.5 * polar * dt
        ) * (w_rel - w_n * n)
        sigma = b.normal_force / area + wp.length(b.bending_moment) * rb / (0.5 * polar)
        tau = wp.length(b.tangential_force) / area + wp.abs(b.twisting_moment) * rb / polar
        if sigma >= p.bond_critical_normal_stress or tau >= p.bond_critical_shear_stress:
            b = BondState()
            b.broken = 1
            if i < j:
                wp.atomic_add(broken_count, 0, 1)
        else:
            force = b.tangential_force - b.normal_force * n
            f = f + force
            t = t + wp.cross(g.lever, force) + b.twisting_moment * n + b.bending_moment
        bond_state[slot] = b
    particle_f[i] = particle_f[i] + f
    particle_torque[i] = particle_torque[i] + t
