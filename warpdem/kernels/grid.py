"""A cell grid built by counting sort, from kernels only.

``wp.HashGrid`` sorts with a radix sort that allocates scratch memory, which a conditional node
of a CUDA graph cannot hold; this grid is built by an atomic count per cell, an exclusive scan
(tile scans, recursively over the tile totals) and a scatter, so a rebuild can sit inside the
captured step and run only when the device decides. Cells are cubes of ``cell`` (m) hashed into
``dims[0] x dims[1] x dims[2]`` buckets (each a power of two, z varying fastest) by wrapping their
integer coordinates; each world is shifted through the table (different worlds rarely share a
bucket, and never interact: queries filter by world).
"""
import warp as wp

from .packed import centre, load_vec4, store_vec4

SCAN_TILE = wp.constant(1024)
WORLD_SHIFT = wp.constant(7919)  # buckets between worlds (a prime)


@wp.func
def wrap(a: int, dim: int) -> int:
    """The residue a mod dim for a power-of-two dim, negative a included (two's complement)."""
    return a & (dim - 1)


@wp.func
def cell_coordinates(x: wp.vec3, inv_cell: float) -> wp.vec3i:
    """Integer coordinates of the cell holding point x (m), for cells of size 1 / inv_cell (m)."""
    return wp.vec3i(int(wp.floor(x[0] * inv_cell)), int(wp.floor(x[1] * inv_cell)), int(wp.floor(x[2] * inv_cell)))


@wp.func
def bucket(c: wp.vec3i, world: int, dims: wp.vec3i) -> int:
    """Bucket of integer cell ``c`` of ``world``."""
    h = (wrap(c[0], dims[0]) * dims[1] + wrap(c[1], dims[1])) * dims[2] + wrap(c[2], dims[2])
    return wrap(h + world * WORLD_SHIFT, dims[0] * dims[1] * dims[2])


@wp.kernel
def count_cells(
    particle_sphere: wp.array(dtype=wp.vec4),
    particle_world: wp.array(dtype=wp.int32),
    inv_cell: float,
    dims: wp.vec3i,
    particle_rank: wp.array(dtype=wp.int32),
    bucket_count: wp.array(dtype=wp.int32),
):
    """Count the particles of each bucket; each particle's rank among those of its bucket."""
    i = wp.tid()
    b = bucket(cell_coordinates(centre(load_vec4(particle_sphere, i)), inv_cell), particle_world[i], dims)
    particle_rank[i] = wp.atomic_add(bucket_count, b, 1)


@wp.kernel
def scan_tiles(values: wp.array(dtype=wp.int32), scanned: wp.array(dtype=wp.int32),
               tile_totals: wp.array(dtype=wp.int32)):
    """Exclusive scan within each tile of SCAN_TILE values; the tile's total into tile_totals."""
    b, _lane = wp.tid()
    t = wp.tile_load(values, shape=SCAN_TILE, offset=b * SCAN_TILE)
    wp.tile_store(scanned, wp.tile_scan_exclusive(t), offset=b * SCAN_TILE)
    wp.tile_store(tile_totals, wp.tile_sum(t), offset=b)


@wp.kernel
def add_tile_offsets(scanned: wp.array(dtype=wp.int32), tile_offsets: wp.array(dtype=wp.int32)):
    """Add to each tile's scanned values the exclusive scan of the tile totals before it."""
    i = wp.tid()
    scanned[i] = scanned[i] + tile_offsets[i // SCAN_TILE]


@wp.kernel
def scatter_particles(
    particle_sphere: wp.array(dtype=wp.vec4),
    particle_world: wp.array(dtype=wp.int32),
    inv_cell: float,
    dims: wp.vec3i,
    particle_rank: wp.array(dtype=wp.int32),
    bucket_start: wp.array(dtype=wp.int32),
    sorted_particles: wp.array(dtype=wp.int32),
    sorted_sphere: wp.array(dtype=wp.vec4),
):
    """Particle ids in bucket order, with their centre and radius beside them (x, y, z, R):
    a query then reads each bucket's candidates from contiguous memory."""
    i = wp.tid()
    sphere = load_vec4(particle_sphere, i)
    s = bucket_start[bucket(cell_coordinates(centre(sphere), inv_cell), particle_world[i], dims)] + particle_rank[i]
    sorted_particles[s] = i
    store_vec4(sorted_sphere, s, sphere)


@wp.kernel
def order_buckets(
    bucket_start: wp.array(dtype=wp.int32),
    bucket_count: wp.array(dtype=wp.int32),
    sorted_particles: wp.array(dtype=wp.int32),
    sorted_sphere: wp.array(dtype=wp.vec4),
):
    """Sort each bucket's particles by index (insertion sort: buckets hold a few): the atomic
    ranks of count_cells come in whatever order the threads ran, and the contact lists -- and
    with them the order of every force sum -- must not depend on it. The GPU then repeats a
    run bit for bit, as the CPU does."""
    b = wp.tid()
    start = bucket_start[b]
    for k in range(start + 1, start + bucket_count[b]):
        j = sorted_particles[k]
        sphere = sorted_sphere[k]
        m = k
        while m > start and sorted_particles[m - 1] > j:
            sorted_particles[m] = sorted_particles[m - 1]
            sorted_sphere[m] = sorted_sphere[m - 1]
            m -= 1
        sorted_particles[m] = j
        sorted_sphere[m] = sphere
