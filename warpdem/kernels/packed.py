"""Particle data packed four floats to a 16-byte element, moved with one vector access.

The pair kernel reads a partner's data at a random address: each separate array it reads costs
a memory sector, and each scalar load an instruction. So the state keeps each particle's centre
with its radius (``State.particle_sphere``), and the model its static properties in one vector
(``Model.particle_properties``: radius, inverse mass, inverse inertia and the material id's
bits). Warp's vector copies are four scalar accesses (``wp.vec4`` is 4-byte aligned); these
native functions emit CUDA's 16-byte ``ld.global.v4.f32`` and ``st.global.v4.f32``. They need
a 16-byte aligned address: whole Warp arrays of ``wp.vec4`` (their base is aligned), not views
at an offset.
"""
import warp as wp

_LOAD_VEC4_SNIPPET = """
#if defined(__CUDA_ARCH__)
const float4 v = *reinterpret_cast<const float4*>(wp::address(values, i));
return wp::vec4(v.x, v.y, v.z, v.w);
#else
return wp::address(values, i)[0];
#endif
"""

_STORE_VEC4_SNIPPET = """
#if defined(__CUDA_ARCH__)
*reinterpret_cast<float4*>(wp::address(values, i)) = make_float4(v[0], v[1], v[2], v[3]);
#else
wp::address(values, i)[0] = v;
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


@wp.func_native(_LOAD_VEC4_SNIPPET)
def load_vec4(values: wp.array(dtype=wp.vec4), i: int) -> wp.vec4:
    """Element i of ``values`` in one 16-byte load."""
    ...


@wp.func_native(_STORE_VEC4_SNIPPET)
def store_vec4(values: wp.array(dtype=wp.vec4), i: int, v: wp.vec4):
    """Write ``v`` to element i of ``values`` in one 16-byte store."""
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
