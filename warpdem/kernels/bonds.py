"""Bonded-particle model (Hertz-Mindlin with bonding, as in EDEM; Potyondy & Cundall 2004).

A bond is a cylinder of radius R_B joining two particles. Its force and moment grow
incrementally with the relative motion at the bond (normal and shear stiffness per unit area
S_n, S_t in N/m^3):

    dF_n = S_n A v_n dt (tension positive),  dF_t = -S_t A v_t dt,
    dM_n = -S_t J w_n dt,                    dM_t = -S_n (J/2) w_t dt,
    A = pi R_B^2,  J = pi R_B^4 / 2,

and it breaks for good once sigma = F_n/A + |M_t| R_B/(J/2) >= sigma_c or
tau = |F_t|/A + |M_n| R_B/J >= tau_c.

Bonds are held in rows laid out as the contact list's (slices of ``ROW_SLICE`` rows, each slice
as wide as its longest row; :func:`~warpdem.kernels.broadphase.slice_widths`), formed once from
the contact list and then only ever broken: an entry is the partner's index with an intact bit
(:func:`~warpdem.kernels.broadphase.make_entry`). As the contacts, a bond is held by both its
particles when pairs are gathered (each evaluates its own half, written symmetrically so that
the halves stay exactly equal and opposite and break in the same step), or, when pairs are
evaluated once, by the one particle that lists the pair, which adds the partner's equal and
opposite force and moment with atomics (:func:`~warpdem.kernels.contact.add_wrench`): half the
evaluations and half the storage. Contact forces act on top.
"""
import warp as wp

from .arrays import ContactListArrays, ParticleArrays
from .broadphase import (
    ContactRow,
    contact_row,
    entry_active,
    entry_partner,
    first_slot,
    listed_count,
    make_entry,
    row_slot,
    slice_width,
)
from .contact import add_wrench
from .contact_laws import pair_geometry, pair_parameters, rotate_onto_tangent_plane
from .packed import centre, load_snippet, load_vec4, particle_material, store_snippet


@wp.struct
class BondState:
    """What a bond carries (32 bytes), on the particle that holds it."""

    normal_force: wp.float32  # tension positive (N)
    tangential_force: wp.vec3  # on the holding particle (N)
    twisting_moment: wp.float32  # about the bond axis, on the holding particle (N m)
    bending_moment: wp.vec3  # on the holding particle (N m)


@wp.func_native(load_snippet("bond_state", "slot", "half"))
def load_bond_half(bond_state: wp.array(dtype=BondState), slot: int, half: int) -> wp.vec4:
    """Half 0 (normal force, tangential force) or 1 (twisting moment, bending moment) of bond
    ``slot``'s state in one 16-byte load."""
    ...


@wp.func_native(store_snippet("bond_state", "slot", "v", "half"))
def store_bond_half(bond_state: wp.array(dtype=BondState), slot: int, half: int, v: wp.vec4):
    """Write half ``half`` of bond ``slot``'s state (see :func:`load_bond_half`) in one 16-byte store."""
    ...


@wp.func
def load_bond_state(bond_state: wp.array(dtype=BondState), slot: int) -> BondState:
    """Bond ``slot``'s state in two 16-byte loads: Warp copies a struct field by field, and a warp's
    4-byte accesses to 32-byte states touch a sector per thread per field."""
    a = load_bond_half(bond_state, slot, 0)
    m = load_bond_half(bond_state, slot, 1)
    b = BondState()
    b.normal_force = a[0]
    b.tangential_force = wp.vec3(a[1], a[2], a[3])
    b.twisting_moment = m[0]
    b.bending_moment = wp.vec3(m[1], m[2], m[3])
    return b


@wp.func
def store_bond_state(bond_state: wp.array(dtype=BondState), slot: int, b: BondState):
    """Write bond ``slot``'s state in two 16-byte stores."""
    f = b.tangential_force
    m = b.bending_moment
    store_bond_half(bond_state, slot, 0, wp.vec4(b.normal_force, f[0], f[1], f[2]))
    store_bond_half(bond_state, slot, 1, wp.vec4(b.twisting_moment, m[0], m[1], m[2]))


@wp.func
def bond_row(bond_slice_start: wp.array(dtype=wp.int32), i: int) -> ContactRow:
    """Particle i's row of bonds (rows never grow once formed: no spill chunk)."""
    row = ContactRow()
    row.first = first_slot(bond_slice_start, i)
    row.width = slice_width(bond_slice_start, i)
    row.capacity = row.width
    return row


@wp.func
def bondable(i: int, j: int, particles: ParticleArrays, gap: float) -> bool:
    """Whether particles i and j bond: their material pair has a bond radius and their surfaces
    are at most ``gap`` (m) apart."""
    nm = particles.num_materials
    p = pair_parameters(particles.pair_params, nm, particle_material(particles.properties, i, nm),
                        particle_material(particles.properties, j, nm))
    if p.bond_radius <= 0.0:
        return False
    sphere_i = load_vec4(particles.sphere, i)
    sphere_j = load_vec4(particles.sphere, j)
    return wp.length(centre(sphere_i) - centre(sphere_j)) <= sphere_i[3] + sphere_j[3] + gap


@wp.kernel
def form_bonds(
    particles: ParticleArrays,
    rows: ContactListArrays,
    gap: float,
    bond_slice_start: wp.array(dtype=wp.int32),
    bond_count: wp.array(dtype=wp.int32),
    bond: wp.array(dtype=wp.int32),
    bond_state: wp.array(dtype=BondState),
):
    """Bond particle i with each particle of its contact-list row that is :func:`bondable`: a
    full list gives every particle all its bonds, a half list each bond to one particle. With
    no bond rows yet (``bond`` empty) only count them (``bond_count``), for the layout."""
    i = wp.tid()
    n = particles.sphere.shape[0]
    row = contact_row(rows.slice_start, rows.spill, i)
    held = bond_row(bond_slice_start, i)
    c = wp.int32(0)
    for k in range(listed_count(rows.count, row, i)):
        j = entry_partner(rows.entry[row_slot(row, k)])
        if j < n:  # not a boundary
            if bondable(i, j, particles, gap):
                if bond.shape[0] > 0:
                    slot = row_slot(held, c)
                    bond[slot] = make_entry(j, True)
                    bond_state[slot] = BondState()
                c = c + 1
    bond_count[i] = c


# registers per thread of the bond kernel on CUDA, and its threads per block: uncapped it takes 84
# registers, which in Warp's blocks of 256 keep 16 warps per multiprocessor in flight; 80 in blocks
# of 128 keep 24, without spills (ptxas, benchmarks/kernel_registers.py --kernel bond). The kernel
# waits on its partners' data, and more warps in flight hide more of that wait: on an H100 at 1 M
# particles 0.298 against 0.330 ms per launch, the same as 96 in blocks of 128 or 80 in blocks of 256
# (benchmarks/probe_bond_kernel.py --configs)
BOND_KERNEL_REGISTERS = 80
BOND_KERNEL_BLOCK = 128


@wp.kernel(cuda_max_registers=BOND_KERNEL_REGISTERS)
def compute_bond_forces(
    running: wp.array(dtype=wp.int32),
    particles: ParticleArrays,
    bond_slice_start: wp.array(dtype=wp.int32),
    bond_count: wp.array(dtype=wp.int32),
    bond: wp.array(dtype=wp.int32),
    bond_state: wp.array(dtype=BondState),
    bonds_once: int,
    dt: float,
    particle_wrench: wp.array(dtype=wp.vec3),
    broken_count: wp.array(dtype=wp.int32),
):
    """Add every intact bond's force and moment to its particles; break overstressed bonds.
    ``bonds_once`` 1: each bond is held by one particle, which adds the partner's share too
    (atomically); 0: by both, each adding its own. Particles are read as the pair kernel reads
    them (:mod:`warpdem.kernels.packed`)."""
    if running[0] == 0:
        return  # the run has stopped: this step is not taken
    i = wp.tid()
    count = bond_count[i]
    if count == 0:
        return
    sphere_i = load_vec4(particles.sphere, i)
    x_i = centre(sphere_i)
    r_i = sphere_i[3]
    v_i = particles.qd[i]
    w_i = particles.omega[i]
    mat_i = particle_material(particles.properties, i, particles.num_materials)
    f = wp.vec3(0.0)
    t = wp.vec3(0.0)
    row = bond_row(bond_slice_start, i)
    for k in range(count):
        slot = row_slot(row, k)
        e = bond[slot]
        if not entry_active(e):
            continue  # broken
        j = entry_partner(e)
        b = load_bond_state(bond_state, slot)
        p = pair_parameters(particles.pair_params, particles.num_materials, mat_i,
                            particle_material(particles.properties, j, particles.num_materials))
        sphere_j = load_vec4(particles.sphere, j)
        r_j = sphere_j[3]
        g = pair_geometry(x_i, v_i, w_i, r_i, centre(sphere_j), particles.qd[j], particles.omega[j], r_j)
        n = g.normal
        v_rel = g.v_rel
        w_rel = w_i - particles.omega[j]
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
            bond[slot] = make_entry(j, False)
            if bonds_once != 0 or i < j:
                wp.atomic_add(broken_count, 0, 1)
        else:
            force = b.tangential_force - b.normal_force * n
            moment = b.twisting_moment * n + b.bending_moment
            f = f + force
            t = t + wp.cross(g.lever, force) + moment
            if bonds_once != 0:
                lever_j = (r_j - 0.5 * g.overlap) * n
                add_wrench(particle_wrench, j, -force, -(wp.cross(lever_j, force) + moment))
            store_bond_state(bond_state, slot, b)
    if bonds_once != 0:
        add_wrench(particle_wrench, i, f, t)
    else:
        particle_wrench[2 * i] = particle_wrench[2 * i] + f
        particle_wrench[2 * i + 1] = particle_wrench[2 * i + 1] + t
