"""Particle data packed four floats to a 16-byte element, moved with one vector access.

The pair kernel reads a partner's data at a random address: each separate array it reads costs
a memory sector, and each scalar load an instruction. So the state keeps each particle's centre
with its radius (``State.particle_sphere``), and the model its static properties in one vector
(``Model.particle_properties``: radius, inverse mass, inverse inertia and the material id's
bits); a contact's history is 16 bytes as well. Warp's vector and struct copies are scalar
accesses (``wp.vec4`` is 4-byte aligned); these native functions emit CUDA's 16-byte
``ld.global.v4.f32`` and ``st.global.v4.f32``. They need a 16-byte aligned address: whole Warp
arrays of 16-byte elements (their base is aligned), not views at an offset.
"""
import warp as wp

from .contact_laws import ContactHistory


def load_snippet(array: str, index: str, quarter: str = "0") -> str:
    """Native code returning 16 bytes of element ``index`` of ``array`` as a ``wp::vec4``: the
    element itself (16 bytes), or its 16-byte part ``quarter`` (0, 1, ...) of a larger one."""
    return f"""
#if defined(__CUDA_ARCH__)
const float4 v = *(reinterpret_cast<const float4*>(wp::address({array}, {index})) + {quarter});
return wp::vec4(v.x, v.y, v.z, v.w);
#else
return *(reinterpret_cast<const wp::vec4*>(wp::address({array}, {index})) + {quarter});
#endif
"""


def store_snippet(array: str, index: str, value: str, quarter: str = "0") -> str:
    """Native code writing the ``wp::vec4`` ``value`` to element ``index`` of ``array`` (16 bytes),
    or to its 16-byte part ``quarter`` of a larger one."""
    return f"""
#if defined(__CUDA_ARCH__)
float4* p = reinterpret_cast<float4*>(wp::address({array}, {index})) + {quarter};
*p = make_float4({value}[0], {value}[1], {value}[2], {value}[3]);
#else
*(reinterpret_cast<wp::vec4*>(wp::address({array}, {index})) + {quarter}) = {value};
#endif
"""


_FLOAT_BITS_SNIPPET = """
#if defined(__CUDA_ARCH__)
return __float_as_int(f);
#else
union { float f; int i; } bits;
bits.f = f;
return bits.i;
#endif
"""


@wp.func_native(load_snippet("values", "i"))
def load_vec4(values: wp.array(dtype=wp.vec4), i: int) -> wp.vec4:
    """Element i of ``values`` in one 16-byte load."""
    ...


@wp.func_native(store_snippet("values", "i", "v"))
def store_vec4(values: wp.array(dtype=wp.vec4), i: int, v: wp.vec4):
    """Write ``v`` to element i of ``values`` in one 16-byte store."""
    ...


# a contact's history is 16 bytes too (ContactHistory: tangential displacement, max overlap)
@wp.func_native(load_snippet("contact_history", "slot"))
def load_history_vec4(contact_history: wp.array(dtype=ContactHistory), slot: int) -> wp.vec4:
    """Entry ``slot`` of ``contact_history`` as (tangential displacement (m), max overlap (m))."""
    ...


@wp.func_native(store_snippet("contact_history", "slot", "h"))
def store_history_vec4(contact_history: wp.array(dtype=ContactHistory), slot: int, h: wp.vec4):
    """Write (tangential displacement (m), max overlap (m)) to entry ``slot`` of ``contact_history``."""
    ...


@wp.func_native(_FLOAT_BITS_SNIPPET)
def float_bits(f: float) -> int:
    """The 32 bits of ``f`` as an int (how an int rides in a float lane)."""
    ...


@wp.func
def centre(sphere: wp.vec4) -> wp.vec3:
    """Centre (m) of a packed sphere (centre, radius)."""
    return wp.vec3(sphere[0], sphere[1], sphere[2])


@wp.func
def property_material(properties: wp.vec4) -> int:
    """Material id of a particle's packed properties (radius, 1/m, 1/I, material bits)."""
    return float_bits(properties[3])


@wp.func
def particle_material(particle_properties: wp.array(dtype=wp.vec4), i: int, num_materials: int) -> int:
    """Particle i's material id: read from its packed properties only where the model has more
    than one material (a kernel that needs nothing else of them saves the load)."""
    if num_materials == 1:
        return 0
    return property_material(load_vec4(particle_properties, i))
