"""Broadphase: a Verlet neighbour list from a hash grid, with contact history carried over.

Each particle owns ``max_neighbors`` slots (a full list: the pair i-j appears in both i's and
j's slots), so the force kernel gathers per particle without atomics. A pair enters the list
when its gap is below the skin; the list is rebuilt only when some particle has moved more than
half the skin since the last build (checked by
:func:`warpdem.kernels.integration.step_monitor`).
"""
import warp as wp

from .contact_laws import ContactHistory


@wp.kernel
def build_neighbor_list(
    grid: wp.uint64,
    particle_q: wp.array(dtype=wp.vec3),
    particle_radius: wp.array(dtype=float),
    particle_body: wp.array(dtype=wp.int32),
    query_radius: float,
    skin: float,
    max_neighbors: int,
    old_count: wp.array(dtype=wp.int32),
    old_neighbor: wp.array(dtype=wp.int32),
    old_history: wp.array(dtype=ContactHistory),
    old_max_neighbors: int,
    new_count: wp.array(dtype=wp.int32),
    new_neighbor: wp.array(dtype=wp.int32),
    new_history: wp.array(dtype=ContactHistory),
):
    """List every j with |x_i - x_j| < R_i + R_j + skin (never two components of one body);
    copy i-j history from the old list.

    ``new_count[i]`` is the true neighbour count even when it exceeds ``max_neighbors``, so the
    caller can detect overflow, enlarge the slots and build again.
    """
    i = wp.tid()
    x_i = particle_q[i]
    r_i = particle_radius[i]
    body_i = particle_body[i]
    n_old = wp.min(old_count[i], old_max_neighbors)
    count = int(0)
    query = wp.hash_grid_query(grid, x_i, query_radius)
    j = int(0)
    while wp.hash_grid_query_next(query, j):
        if j != i and (body_i < 0 or particle_body[j] != body_i):
            cutoff = r_i + particle_radius[j] + skin
            if wp.length_sq(x_i - particle_q[j]) < cutoff * cutoff:
                if count < max_neighbors:
                    slot = i * max_neighbors + count
                    new_neighbor[slot] = j
                    carried = ContactHistory()
                    for k in range(n_old):
                        if old_neighbor[i * old_max_neighbors + k] == j:
                            carried = old_history[i * old_max_neighbors + k]
                    new_history[slot] = carried
                count += 1
    new_count[i] = count
