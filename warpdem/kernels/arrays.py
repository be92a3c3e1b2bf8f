"""The argument blocks that the particle and contact-list kernels share, as Warp structs.

A struct of arrays is passed by value, as its arrays would be one by one: a kernel reads an
array through it without another indirection. :meth:`warpdem.contacts.ContactList.arrays` and
:func:`particle_arrays` fill them on the host.
"""
import warp as wp

from .contact_laws import ContactHistory, PairParams


@wp.struct
class ParticleArrays:
    """Every particle's static properties and motion, and the interactions their materials
    index: ``properties`` (model: radius (m), inverse mass (1/kg), inverse inertia
    (1/(kg m^2)), material id bits; :mod:`warpdem.kernels.packed`), ``pair_params`` (model: the
    ``num_materials``^2 table, pair a-b at a * num_materials + b), ``sphere`` (state: centre and
    radius, m), ``qd`` (state: m/s), ``omega`` (state: rad/s)."""

    properties: wp.array(dtype=wp.vec4)
    pair_params: wp.array(dtype=PairParams)
    num_materials: int
    sphere: wp.array(dtype=wp.vec4)
    qd: wp.array(dtype=wp.vec3)
    omega: wp.array(dtype=wp.vec3)


@wp.struct
class ContactListArrays:
    """The rows of a contact list (:mod:`warpdem.kernels.broadphase`): ``slice_start`` (first
    slot of each slice, and the end), ``spill`` (each slice's spill chunk: first slot, columns),
    ``count`` (entries of each row), ``entry`` (partner * 2 + active) and ``history`` (of each
    entry's contact)."""

    slice_start: wp.array(dtype=wp.int32)
    spill: wp.array(dtype=wp.vec2i)
    count: wp.array(dtype=wp.int32)
    entry: wp.array(dtype=wp.int32)
    history: wp.array(dtype=ContactHistory)


def particle_arrays(properties: wp.array, pair_params: wp.array, num_materials: int, sphere: wp.array,
                    qd: wp.array, omega: wp.array) -> ParticleArrays:
    """A :class:`ParticleArrays` of these arrays."""
    s = ParticleArrays()
    s.properties = properties
    s.pair_params = pair_params
    s.num_materials = int(num_materials)
    s.sphere = sphere
    s.qd = qd
    s.omega = omega
    return s
