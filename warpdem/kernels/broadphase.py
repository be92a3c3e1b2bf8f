"""Broadphase: one Verlet contact list per particle, particles and boundaries alike.

Each particle owns a row of slots, laid out in slices of ``ROW_SLICE`` consecutive particles
(sliced ELLPACK): the rows of a slice share its width (its longest row and spare room) and are
interleaved, slot k of particle i at ``slice_start[i // ROW_SLICE] + k * ROW_SLICE + i % ROW_SLICE``,
so that the threads of neighbouring particles read neighbouring memory (two 32-byte sectors
hold the histories of slot k of a whole slice) while storage follows the counts of each slice
rather than the largest count of all. :meth:`warpdem.contacts.ContactList.fit_rows` sets the widths
from the counts. A full list (for a solver that gathers pairs): the pair i-j is listed by both i and j,
so the force kernel gathers per particle without float atomics. A half list (for a solver that
evaluates each pair once): the pair is listed by one of its particles only (:func:`lists_pair`),
which holds its history -- half the entries, half the loop. An entry is ``partner * 2 + active``: ``partner < n`` is a
particle, ``partner = n + b`` is boundary ``b`` (planes first, then meshes); the low bit says
whether the contact exists, so the force kernel reads a slot's history only for contacts that
exist or start. ``contact_count[i]`` is the true
count, even above the row's capacity. A slice whose rows a rebuild overflows gets a spill chunk
(:func:`spill_rows`): more columns, interleaved as the slice's, in the free slots behind the
layout, and the rebuild is redone on the device by the movers it left entries out of
(:func:`ContactRow` tells where each slot of a row lies). Only when those slots run out does the run stop (see
:func:`finish_list_rebuild`) for the host to lay every row out anew,
spill chunks folded in.

Tool meshes are listed in a second pass (:func:`list_mesh_contacts`) over only the particles the
first marks as near a tool (``mesh_candidates``): the BVH query that finds them is large code,
and kept out of the kernel every particle runs it stays cheap. The force kernels use the same
split (:mod:`warpdem.kernels.contact`).

A partner is listed when its gap is below the skin. The list is rebuilt in place when some
particle has moved more than half the skin since its list was built (see
:mod:`warpdem.kernels.integration`), so no contact can start unlisted. Existing contacts keep
their slot contents and history across a rebuild: they are compacted to the front and newly
found partners appended behind them.

A rebuild is local: only the movers rebuild their lists -- the particles that have moved
``MOVER_FRACTION`` of half the skin since their lists were built (mostly those a tool pushes;
taking those about to trigger along spaces the rebuilds) -- and take their present position as
their reference; the others keep theirs. A mover lists a resting partner j within
R_i + R_j + skin + d_j, d_j being how far j has moved from its own reference, and writes itself
into j's list if j lacks it, so that both lists of a pair always agree (in a half list: it lists
the resting partners whose pairs are its own, and writes itself into the lists of the others).
Whatever the two references' ages, a pair then stays listed in both lists while its distance is below
R_i + R_j + skin - d_i - d_j, and d_i, d_j < skin/2 keep every touching pair in it. A partner a
mover drops may linger, not touching, in the resting particle's list until that one rebuilds. A
full rebuild (every particle a mover) is done first and on request.

A tool that has moved half the skin while no particle has needs only its own entries renewed:
the mesh relist (:func:`mark_mesh_candidates`, then :func:`list_mesh_contacts`) re-marks the
particles near each tool and appends the meshes newly within reach, leaving every particle and
plane entry, and every existing mesh entry with its history, where it is. Mesh entries are
therefore listed within ``MESH_SKIN_FACTOR`` skins: a particle may have moved up to half a skin
between its own last build and a relist, and half a skin after it, while the tool moves half a
skin, so 1.5 skins bound the approach of a particle and a tool between two listings.
"""
import warp as wp

from .arrays import ContactListArrays
from .contact_laws import ContactHistory
from .grid import bucket, cell_coordinates
from .packed import centre, load_vec4

# no loop of this module is unrolled: unrolled, the 3 x 3 cell columns of the rebuild put nine
# copies of the mover's code in the kernel, which ran 2.8x slower on an H100 (4.2 against
# 1.5 ms per full rebuild at 1 M particles, 96 against 48 registers: benchmarks/profile_step.py)
wp.set_module_options({"max_unroll": 1})

# mesh entries are listed within this many skins (see the module docstring)
MESH_SKIN_FACTOR = wp.constant(1.5)
# particles per slice of the contact list's layout: 4 x 16 B histories fill two 32 B memory sectors
ROW_SLICE = wp.constant(4)
# what a slot beyond a row's count holds (no partner): a stale copy of a partner there could be
# taken for a listed one by a mover scanning a list that others are appending to
NO_ENTRY = wp.constant(-2)  # partner -1, not in contact
# values of the rebuild request (ContactList.need_rebuild)
REBUILD_MOVERS = wp.constant(1)
REBUILD_ALL = wp.constant(2)
# a local rebuild takes as movers the particles that have moved this fraction of half the skin
# (measured on the CPU soil bin of profile_step.py, 20 k: 1 -> a rebuild every step, 0.5 -> 42
# and 0.25 -> 37 in 200 steps, 0.1 -> 37 with more movers each)
MOVER_FRACTION = 0.25


@wp.func
def has_moved(x: wp.vec3, reference: wp.vec3, move_limit_sq: float) -> bool:
    """Whether a particle at ``x`` is farther than sqrt(move_limit_sq) (m) from the position its
    list was built at; a negative limit makes every particle a mover."""
    return wp.length_sq(x - reference) > move_limit_sq


@wp.func
def rebuild_move_limit(need_rebuild: wp.array(dtype=wp.int32), move_limit_sq: float) -> float:
    """The mover threshold (m^2) of the rebuild asked for: ``move_limit_sq`` for a local
    rebuild, -1 (everyone) for a full one."""
    if need_rebuild[0] >= REBUILD_ALL:
        return -1.0
    return move_limit_sq


@wp.func
def lists_pair(i: int, j: int) -> bool:
    """In a half list, whether particle i (rather than j) lists the pair i-j and holds its
    history: the lower index when i + j is even, the higher when it is odd (host twin
    :func:`warpdem.contacts.lists_pair`). A particle then lists about half its neighbours wherever
    it stands in the order; by the lower index alone, one early in its neighbourhood's order lists
    nearly all and one late nearly none, and a warp loops as long as its longest row (on the
    100 k soil bin the rows of a warp are 0.515 full so, 0.586 by parity: benchmarks/profile_step.py)."""
    if (i + j) % 2 == 0:
        return i < j
    return i > j


@wp.func
def entry_partner(entry: wp.int32) -> wp.int32:
    """Particle index, or particle count + boundary id, of a contact-list entry."""
    return entry >> 1


@wp.func
def entry_active(entry: wp.int32) -> bool:
    """True where the contact of a contact-list entry exists (its low bit is set)."""
    return (entry & 1) != 0


@wp.func
def make_entry(partner: wp.int32, active: bool) -> wp.int32:
    """The contact-list entry of ``partner`` (see :func:`entry_partner`), its contact marked as
    existing where ``active`` (see :func:`entry_active`)."""
    e = partner * 2
    if active:
        e = e + 1
    return e


@wp.struct
class ContactRow:
    """Where particle i's row lies: slots 0 .. ``width`` - 1 in its slice's rows (slot k at
    ``first + k * ROW_SLICE``), then slots ``width`` .. ``capacity`` - 1 in its slice's spill
    chunk, if a rebuild gave the slice one (slot k at ``spill_first + (k - width) * ROW_SLICE``)."""

    first: int
    width: int
    spill_first: int
    capacity: int


@wp.func
def slice_width(slice_start: wp.array(dtype=wp.int32), i: int) -> int:
    """Slots per row of particle i's slice in the layout ``slice_start`` (its spill chunk aside)."""
    s = i // ROW_SLICE
    return (slice_start[s + 1] - slice_start[s]) // ROW_SLICE


@wp.func
def first_slot(slice_start: wp.array(dtype=wp.int32), i: int) -> int:
    """Slot 0 of particle i's row in the layout ``slice_start``; slot k is ``k * ROW_SLICE`` further."""
    return slice_start[i // ROW_SLICE] + i % ROW_SLICE


@wp.func
def contact_row(slice_start: wp.array(dtype=wp.int32), contact_spill: wp.array(dtype=wp.vec2i), i: int) -> ContactRow:
    """Particle i's row: its slice of the layout and the slice's spill chunk (``contact_spill``:
    first slot, columns; no columns where the slice has none)."""
    spill = contact_spill[i // ROW_SLICE]
    row = ContactRow()
    row.first = first_slot(slice_start, i)
    row.width = slice_width(slice_start, i)
    row.spill_first = spill[0] + i % ROW_SLICE
    row.capacity = row.width + spill[1]
    return row


@wp.func
def row_slot(row: ContactRow, k: int) -> int:
    """The slot of entry k of ``row``."""
    if k < row.width:
        return row.first + k * ROW_SLICE
    return row.spill_first + (k - row.width) * ROW_SLICE


@wp.func
def listed_count(contact_count: wp.array(dtype=wp.int32), row: ContactRow, i: int) -> int:
    """Entries stored in particle i's row (its count, unless that overflowed the row)."""
    return wp.min(contact_count[i], row.capacity)


@wp.func
def already_listed(contact: wp.array(dtype=wp.int32), row: ContactRow, kept: int, partner: int) -> bool:
    """Whether one of the first ``kept`` entries of ``row`` is ``partner``."""
    for k in range(kept):
        if entry_partner(contact[row_slot(row, k)]) == partner:
            return True
    return False


@wp.func
def append_entry(contact: wp.array(dtype=wp.int32), row: ContactRow, count: int, partner: int) -> int:
    """Append a partner not in contact to ``row`` (its history slot is not read until the
    contact starts); returns the new count, which may exceed the row's capacity."""
    if count < row.capacity:
        contact[row_slot(row, count)] = make_entry(partner, False)
    return count + 1


@wp.func
def note_overflow(list_overflow: wp.array(dtype=wp.int32), count: int, capacity: int):
    """Flag ``list_overflow[0]`` when a row's count exceeds its capacity (every writer writes 1)."""
    if count > capacity:
        list_overflow[0] = 1


@wp.func
def list_in_resting_row(
    contact: wp.array(dtype=wp.int32),
    contact_count: wp.array(dtype=wp.int32),
    slice_start: wp.array(dtype=wp.int32),
    contact_spill: wp.array(dtype=wp.vec2i),
    j: int,
    i: int,
    list_overflow: wp.array(dtype=wp.int32),
    row_extended: wp.array(dtype=wp.uint8),
) -> bool:
    """Append mover i to the list of a particle j that is not rebuilding, unless it is there,
    and flag j's list for :func:`sort_new_partners`; returns whether j's row had no room left.

    Other movers may append to j's list at the same time (hence the atomic count); none of
    them writes i, so the scan cannot miss an entry of i that matters."""
    row = contact_row(slice_start, contact_spill, j)
    if already_listed(contact, row, listed_count(contact_count, row, j), i):
        return False
    c = wp.atomic_add(contact_count, j, 1)
    if c < row.capacity:
        contact[row_slot(row, c)] = make_entry(i, False)
    row_extended[j] = wp.uint8(1)
    note_overflow(list_overflow, c + 1, row.capacity)
    return c >= row.capacity


@wp.func
def sort_new_partners(contact: wp.array(dtype=wp.int32), row: ContactRow, count: int):
    """Order the entries of a resting list (``row``) that are not in contact by partner, in the
    slots they hold.

    Movers append to a resting list in whatever order their threads run; ordered, the list (and
    so the order in which the force kernel sums j's forces) is the same on every run. Entries
    not in contact have no history, so they may change slots; contacts keep theirs."""
    for a in range(count):
        e_a = contact[row_slot(row, a)]
        if entry_active(e_a):
            continue
        for b in range(a + 1, count):
            e_b = contact[row_slot(row, b)]
            if not entry_active(e_b) and e_b < e_a:
                contact[row_slot(row, b)] = e_a
                e_a = e_b
        contact[row_slot(row, a)] = e_a


@wp.func
def near_mesh_box(x_local: wp.vec3, lower: wp.vec3, upper: wp.vec3, reach: float) -> bool:
    """Whether ``x_local`` (the mesh's frame) lies within ``reach`` (m) of its bounding box."""
    lo = lower - wp.vec3(reach)
    hi = upper + wp.vec3(reach)
    inside = x_local[0] > lo[0] and x_local[1] > lo[1] and x_local[2] > lo[2]
    return inside and x_local[0] < hi[0] and x_local[1] < hi[1] and x_local[2] < hi[2]


@wp.func
def boundary_in_world(boundary_world: int, world: int) -> bool:
    """A boundary of world -1 belongs to every world."""
    return boundary_world < 0 or boundary_world == world


@wp.func
def near_a_tool(
    x_i: wp.vec3,
    world_i: int,
    reach: float,
    mesh_world: wp.array(dtype=wp.int32),
    mesh_lower: wp.array(dtype=wp.vec3),
    mesh_upper: wp.array(dtype=wp.vec3),
    mesh_transform: wp.array(dtype=wp.transform),
) -> bool:
    """Whether ``x_i`` lies within ``reach`` (m) of the bounding box of a mesh of its world. A
    particle touching a mesh, or in tension with it, always is (``reach`` covers R_i and the
    tension range)."""
    for m in range(mesh_world.shape[0]):
        if boundary_in_world(mesh_world[m], world_i):
            x_local = wp.transform_point(wp.transform_inverse(mesh_transform[m]), x_i)
            if near_mesh_box(x_local, mesh_lower[m], mesh_upper[m], reach):
                return True
    return False


@wp.kernel
def rebuild_contact_list(
    sorted_particles: wp.array(dtype=wp.int32),
    sorted_sphere: wp.array(dtype=wp.vec4),
    bucket_start: wp.array(dtype=wp.int32),
    bucket_count: wp.array(dtype=wp.int32),
    grid_dims: wp.vec3i,
    cell: float,
    particle_sphere: wp.array(dtype=wp.vec4),
    reference_q: wp.array(dtype=wp.vec3),
    particle_inv_mass: wp.array(dtype=float),
    particle_body: wp.array(dtype=wp.int32),
    particle_world: wp.array(dtype=wp.int32),
    max_radius: float,
    skin: float,
    need_rebuild: wp.array(dtype=wp.int32),
    move_limit_sq: float,
    plane_point: wp.array(dtype=wp.vec3),
    plane_normal: wp.array(dtype=wp.vec3),
    plane_world: wp.array(dtype=wp.int32),
    half_list: int,
    flagged_only: int,
    rows: ContactListArrays,
    list_overflow: wp.array(dtype=wp.int32),
    row_extended: wp.array(dtype=wp.uint8),
    relist: wp.array(dtype=wp.uint8),
):
    """Rebuild the list of particle i if it is a mover (see the module docstring): keep its
    existing contacts, append every particle and plane within the skin (never two components of
    one body, never another world), and write i into the list of each resting partner that
    lacks it. With ``half_list`` (1) a particle pair is listed once (:func:`lists_pair`): i
    lists only the partners whose pairs are its own and writes itself into the lists of the
    other resting partners. Tool meshes follow in :func:`mark_mesh_candidates` and :func:`list_mesh_contacts`.

    Threads take particles in cell order (``sorted_particles``), so a warp's neighbours are near
    in memory. The grid's cells (edge ``cell`` >= the largest cutoff, R_i + ``max_radius`` +
    ``skin`` + the largest resting displacement) are those of :mod:`warpdem.kernels.grid`.
    ``rows.count[i]`` is the true count even above the row's capacity; ``list_overflow[0]``
    says whether some row overflowed, so that the caller gives the rows room, and ``relist[i]``
    whether mover i left out an entry for want of room (in its own row or a resting partner's):
    the rebuild redone with ``flagged_only`` (1) is that of these movers alone."""
    i = sorted_particles[wp.tid()]
    # the redo after spill chunks is that of the few movers flagged: every other thread leaves
    # on one byte (its list came out whole; its reference is set after the redo, with every mover's)
    if flagged_only != 0 and relist[i] == wp.uint8(0):
        return
    n = particle_sphere.shape[0]
    sphere_i = load_vec4(particle_sphere, i)
    x_i = centre(sphere_i)
    limit = rebuild_move_limit(need_rebuild, move_limit_sq)
    if not has_moved(x_i, reference_q[i], limit):
        return
    left_out = wp.bool(False)
    local = limit >= 0.0
    margin = wp.float32(0.0)  # how far a resting partner may have moved from its reference
    if local:
        margin = wp.sqrt(limit)
    r_i = sphere_i[3]
    body_i = particle_body[i]
    world_i = particle_world[i]
    num_planes = plane_point.shape[0]
    row = contact_row(rows.slice_start, rows.spill, i)
    # existing contacts first, in their order (kept <= k: compacting in place is safe)
    kept = wp.int32(0)
    listed_before = listed_count(rows.count, row, i)
    for k in range(listed_before):
        e = rows.entry[row_slot(row, k)]
        # a half list keeps a contact only where the pair is i's to list (a full list's other entry goes)
        partner = entry_partner(e)
        if entry_active(e) and (half_list == 0 or partner >= n or lists_pair(i, partner)):
            if kept != k:
                rows.entry[row_slot(row, kept)] = e
                rows.history[row_slot(row, kept)] = rows.history[row_slot(row, k)]
            kept += 1
    count = kept
    inv_cell = 1.0 / cell
    home = cell_coordinates(x_i, inv_cell)
    # every partner lies within reach of x_i (padded against rounding at cell faces); of the 3x3
    # columns of cells around home, visit only the cells that sphere touches
    reach = (r_i + max_radius + skin + margin) * 1.0001
    for column in range(9):
        cx = home[0] + column // 3 - 1
        cy = home[1] + column % 3 - 1
        ex = wp.max(wp.max(float(cx) * cell - x_i[0], x_i[0] - float(cx + 1) * cell), 0.0)
        ey = wp.max(wp.max(float(cy) * cell - x_i[1], x_i[1] - float(cy + 1) * cell), 0.0)
        left_sq = reach * reach - ex * ex - ey * ey
        if left_sq < 0.0:
            continue
        h = wp.sqrt(left_sq)
        z_lo = wp.max(int(wp.floor((x_i[2] - h) * inv_cell)), home[2] - 1)
        z_hi = wp.min(int(wp.floor((x_i[2] + h) * inv_cell)), home[2] + 1)
        b_lo = bucket(wp.vec3i(cx, cy, z_lo), world_i, grid_dims)
        b_hi = bucket(wp.vec3i(cx, cy, z_hi), world_i, grid_dims)
        # the cells of a column are consecutive buckets unless the table wraps between them:
        # then one contiguous run of particles, else one run per cell
        contiguous = b_hi - b_lo == z_hi - z_lo
        runs = z_hi - z_lo + 1
        if contiguous:
            runs = 1
        for r in range(runs):
            first = b_lo
            last = b_hi
            if not contiguous:
                first = bucket(wp.vec3i(cx, cy, z_lo + r), world_i, grid_dims)
                last = first
            for s in range(bucket_start[first], bucket_start[last] + bucket_count[last]):
                sphere = load_vec4(sorted_sphere, s)  # contiguous: the cheap distance test first
                cutoff = r_i + sphere[3] + skin
                x_j = wp.vec3(sphere[0], sphere[1], sphere[2])
                dist_sq = wp.length_sq(x_i - x_j)
                if dist_sq < (cutoff + margin) * (cutoff + margin):
                    j = sorted_particles[s]
                    if j != i and particle_world[j] == world_i and (body_i < 0 or particle_body[j] != body_i):
                        resting = False
                        if local:
                            resting = not has_moved(x_j, reference_q[j], limit)
                            if resting:
                                cutoff = cutoff + wp.length(x_j - reference_q[j])
                        if dist_sq < cutoff * cutoff:
                            theirs = half_list != 0 and not lists_pair(i, j)  # the pair is j's to list
                            listed_here = False
                            if not theirs and not already_listed(rows.entry, row, kept, j):
                                count = append_entry(rows.entry, row, count, j)
                                listed_here = True
                            # a resting partner holds the pair too (full list) or instead (half list,
                            # the pair j's); a moving one lists it itself. One call: its atomics inline once
                            if resting and ((listed_here and half_list == 0) or theirs):
                                if list_in_resting_row(rows.entry, rows.count, rows.slice_start, rows.spill, j, i,
                                                       list_overflow, row_extended):
                                    left_out = True
    # boundaries act on free particles only (kinematic particles ignore them)
    if particle_inv_mass[i] > 0.0:
        reach_boundary = r_i + skin
        for w in range(num_planes):
            if boundary_in_world(plane_world[w], world_i):
                if wp.dot(x_i - plane_point[w], plane_normal[w]) < reach_boundary:
                    if not already_listed(rows.entry, row, kept, n + w):
                        count = append_entry(rows.entry, row, count, n + w)
    for k in range(count, listed_before):
        rows.entry[row_slot(row, k)] = NO_ENTRY
    rows.count[i] = count
    note_overflow(list_overflow, count, row.capacity)
    flag = wp.uint8(0)
    if left_out or count > row.capacity:
        flag = wp.uint8(1)
    relist[i] = flag


@wp.kernel
def list_mesh_contacts(
    mesh_candidates: wp.array(dtype=wp.int32),
    mesh_candidate_count: wp.array(dtype=wp.int32),
    particle_q: wp.array(dtype=wp.vec3),
    particle_radius: wp.array(dtype=float),
    particle_world: wp.array(dtype=wp.int32),
    skin: float,
    num_planes: int,
    mesh_id: wp.array(dtype=wp.uint64),
    mesh_world: wp.array(dtype=wp.int32),
    mesh_lower: wp.array(dtype=wp.vec3),
    mesh_upper: wp.array(dtype=wp.vec3),
    mesh_transform: wp.array(dtype=wp.transform),
    rows: ContactListArrays,
    list_overflow: wp.array(dtype=wp.int32),
):
    """The second pass of a rebuild or a mesh relist (one thread per entry of
    ``mesh_candidates``; the first ``mesh_candidate_count[0]`` work): append every mesh whose
    surface is within ``MESH_SKIN_FACTOR`` skins of a candidate particle and that its list does
    not hold yet."""
    t = wp.tid()
    if t >= mesh_candidate_count[0]:
        return
    i = mesh_candidates[t]
    n = particle_q.shape[0]
    x_i = particle_q[i]
    reach = particle_radius[i] + MESH_SKIN_FACTOR * skin
    count = rows.count[i]
    row = contact_row(rows.slice_start, rows.spill, i)
    listed = listed_count(rows.count, row, i)
    for m in range(mesh_id.shape[0]):
        if boundary_in_world(mesh_world[m], particle_world[i]):
            x_local = wp.transform_point(wp.transform_inverse(mesh_transform[m]), x_i)
            if near_mesh_box(x_local, mesh_lower[m], mesh_upper[m], reach):
                q = wp.mesh_query_point_sign_normal(mesh_id[m], x_local, reach)
                if q.result:
                    b = n + num_planes + m
                    if not already_listed(rows.entry, row, listed, b):
                        count = append_entry(rows.entry, row, count, b)
    rows.count[i] = count
    note_overflow(list_overflow, count, row.capacity)


@wp.kernel
def mark_mesh_candidates(
    particle_q: wp.array(dtype=wp.vec3),
    particle_radius: wp.array(dtype=float),
    particle_inv_mass: wp.array(dtype=float),
    particle_world: wp.array(dtype=wp.int32),
    skin: float,
    mesh_world: wp.array(dtype=wp.int32),
    mesh_lower: wp.array(dtype=wp.vec3),
    mesh_upper: wp.array(dtype=wp.vec3),
    mesh_transform: wp.array(dtype=wp.transform),
    mesh_candidates: wp.array(dtype=wp.int32),
    mesh_candidate_count: wp.array(dtype=wp.int32),
):
    """The first pass of listing the tool meshes (after a rebuild, or alone when only a tool has
    moved): every free particle within ``MESH_SKIN_FACTOR`` skins of a mesh's bounding box
    becomes a candidate (:func:`near_a_tool`); its list is not read."""
    i = wp.tid()
    if particle_inv_mass[i] > 0.0:
        if near_a_tool(particle_q[i], particle_world[i], particle_radius[i] + MESH_SKIN_FACTOR * skin, mesh_world,
                       mesh_lower, mesh_upper, mesh_transform):
            c = wp.atomic_add(mesh_candidate_count, 0, 1)
            if c < mesh_candidates.shape[0]:  # beyond: the true count tells the caller to grow
                mesh_candidates[c] = i


@wp.kernel
def finish_local_rebuild(
    particle_q: wp.array(dtype=wp.vec3),
    need_rebuild: wp.array(dtype=wp.int32),
    move_limit_sq: float,
    rows: ContactListArrays,
    list_overflow: wp.array(dtype=wp.int32),
    reference_q: wp.array(dtype=wp.vec3),
    row_extended: wp.array(dtype=wp.uint8),
):
    """After :func:`rebuild_contact_list`: each mover's present position becomes its reference;
    each resting list that movers appended to is put in order (:func:`sort_new_partners`).
    Unless some row overflowed: the rebuild is then redone, by the same movers, once the rows
    that overflowed have room (:func:`spill_rows`, or a layout by the host)."""
    if list_overflow[0] != 0:
        return
    i = wp.tid()
    x = particle_q[i]
    if has_moved(x, reference_q[i], rebuild_move_limit(need_rebuild, move_limit_sq)):
        reference_q[i] = x
    elif row_extended[i] != wp.uint8(0):
        row_extended[i] = wp.uint8(0)
        row = contact_row(rows.slice_start, rows.spill, i)
        sort_new_partners(rows.entry, row, listed_count(rows.count, row, i))


@wp.kernel
def finish_list_rebuild(
    list_overflow: wp.array(dtype=wp.int32),
    mesh_candidate_count: wp.array(dtype=wp.int32),
    mesh_candidate_capacity: int,
    need_rebuild: wp.array(dtype=wp.int32),
    need_mesh_relist: wp.array(dtype=wp.int32),
    running: wp.array(dtype=wp.int32),
    update_count: wp.array(dtype=wp.int32),
):
    """After a rebuild or a mesh relist: on an overflow that the spill chunks could not take
    (:func:`spill_rows`) stop the run, so that no step runs with a
    truncated list, else clear the requests (a rebuild lists the meshes too) and count them
    (``update_count[0]`` all, and, where it has a second entry, ``[1]`` the full rebuilds: the
    mesh relists' counter has none, since a relist runs only while no rebuild is asked for,
    :func:`warpdem.kernels.integration.list_updates_wanted`).

    The host then grows what overflowed (lays the rows out anew, or lengthens the candidate
    list) and the update is redone: the movers of an overflowed rebuild keep their references
    (:func:`warpdem.kernels.broadphase.finish_local_rebuild`), so they are movers again, and
    whatever entries a row could not hold are found again."""
    if list_overflow[0] != 0 or mesh_candidate_count[0] > mesh_candidate_capacity:
        running[0] = 0
    else:
        if need_rebuild[0] >= REBUILD_ALL and update_count.shape[0] > 1:
            update_count[1] = update_count[1] + 1
        update_count[0] = update_count[0] + 1
        need_rebuild[0] = 0
        need_mesh_relist[0] = 0


@wp.func
def longest_count(contact_count: wp.array(dtype=wp.int32), s: int) -> int:
    """The largest count of the rows of slice s (true counts: those of rows that overflowed too)."""
    n = contact_count.shape[0]
    longest = wp.int32(0)
    for lane in range(ROW_SLICE):
        i = s * ROW_SLICE + lane
        if i < n:
            longest = wp.max(longest, contact_count[i])
    return longest


@wp.kernel
def slice_widths(
    contact_count: wp.array(dtype=wp.int32),
    spare: int,
    slice_slots: wp.array(dtype=wp.int32),
):
    """The slots of each slice when the rows are laid out anew (one thread per slice): the
    width of its longest row (``contact_count`` holds the true counts, even of rows that
    overflowed) and ``spare`` slots."""
    s = wp.tid()
    slice_slots[s] = (longest_count(contact_count, s) + spare) * ROW_SLICE


@wp.kernel
def move_rows(
    old_rows: ContactListArrays,
    slice_start: wp.array(dtype=wp.int32),
    contact: wp.array(dtype=wp.int32),
    history: wp.array(dtype=ContactHistory),
):
    """Copy each particle's stored entries and their history from its old row (spill chunk
    included) into its row of the layout ``slice_start``, which has no spill chunks (what fits;
    the rest of the row is empty), and make its count (``old_rows.count``, which the new layout
    keeps) the number copied: entries an overflowed row could not hold are found again by the
    rebuild that is redone."""
    i = wp.tid()
    old = contact_row(old_rows.slice_start, old_rows.spill, i)
    first = first_slot(slice_start, i)
    capacity = slice_width(slice_start, i)
    kept = wp.min(listed_count(old_rows.count, old, i), capacity)
    for k in range(kept):
        contact[first + k * ROW_SLICE] = old_rows.entry[row_slot(old, k)]
        history[first + k * ROW_SLICE] = old_rows.history[row_slot(old, k)]
    for k in range(kept, capacity):
        contact[first + k * ROW_SLICE] = NO_ENTRY
    old_rows.count[i] = kept


@wp.func
def spill_columns(
    slice_start: wp.array(dtype=wp.int32),
    spare: int,
    contact_count: wp.array(dtype=wp.int32),
    contact_spill: wp.array(dtype=wp.vec2i),
    s: int,
) -> int:
    """The columns of the spill chunk slice s needs beyond its width after a listing: as many as
    its longest count exceeds the width by and ``spare`` more, or 0 where its capacity holds
    every count."""
    width = slice_width(slice_start, s * ROW_SLICE)
    need = longest_count(contact_count, s)
    if need <= width + contact_spill[s][1]:
        return 0
    return need - width + spare


@wp.kernel
def spill_demand(
    rows: ContactListArrays,
    spare: int,
    demand: wp.array(dtype=wp.int64),
):
    """After a listing that overflowed some rows (one thread per slice): add up the slots of the
    spill chunks the slices need (:func:`spill_columns`) in ``demand[0]``."""
    s = wp.tid()
    columns = spill_columns(rows.slice_start, spare, rows.count, rows.spill, s)
    if columns > 0:
        wp.atomic_add(demand, 0, wp.int64(columns * ROW_SLICE))


@wp.kernel
def spill_room(
    spill_end: wp.array(dtype=wp.int32),
    capacity: int,
    demand: wp.array(dtype=wp.int64),
    list_overflow: wp.array(dtype=wp.int32),
):
    """Whether every chunk of :func:`spill_demand` fits in the free slots from ``spill_end[0]``
    to ``capacity``: if not, ``list_overflow[0]`` becomes 2 and none is given, so that the host
    lays the rows out from the true counts, the same whichever threads ran first. Clears the
    demand for the next time."""
    if wp.int64(spill_end[0]) + demand[0] > wp.int64(capacity):
        list_overflow[0] = 2
    demand[0] = wp.int64(0)


@wp.kernel
def spill_rows(
    rows: ContactListArrays,
    spare: int,
    list_overflow: wp.array(dtype=wp.int32),
    spill_end: wp.array(dtype=wp.int32),
    spill_count: wp.array(dtype=wp.int32),
):
    """After :func:`spill_room` found room (one thread per slice): give each slice that needs
    one a spill chunk of :func:`spill_columns` columns, taken from the free slots behind the
    layout (``spill_end[0]``: the first free one), so that the listing can be redone on the
    device without the host laying every row out anew. A slice that had a chunk gets a wider
    one and its entries move there. The counts of the rows become what they store, as after a
    layout (:func:`move_rows`). Where a chunk lies depends on the order the threads run in;
    what the rows hold does not."""
    if list_overflow[0] == 2:
        return
    s = wp.tid()
    n = rows.count.shape[0]
    columns = spill_columns(rows.slice_start, spare, rows.count, rows.spill, s)
    if columns == 0:
        return
    start = wp.atomic_add(spill_end, 0, columns * ROW_SLICE)
    for lane in range(ROW_SLICE):
        i = s * ROW_SLICE + lane
        if i < n:
            old = contact_row(rows.slice_start, rows.spill, i)
            row = contact_row(rows.slice_start, rows.spill, i)  # then moved to the new chunk
            row.spill_first = start + lane
            row.capacity = row.width + columns
            stored = listed_count(rows.count, old, i)
            for k in range(row.width, stored):  # the old chunk's entries (the slice's own stay)
                rows.entry[row_slot(row, k)] = rows.entry[row_slot(old, k)]
                rows.history[row_slot(row, k)] = rows.history[row_slot(old, k)]
            for k in range(wp.max(stored, row.width), row.capacity):
                rows.entry[row_slot(row, k)] = NO_ENTRY
            rows.count[i] = stored
    rows.spill[s] = wp.vec2i(start, columns)
    wp.atomic_add(spill_count, 0, 1)


@wp.kernel
def relist_after_spill(list_overflow: wp.array(dtype=wp.int32), relist: wp.array(dtype=wp.int32)):
    """After :func:`spill_rows`: redo the listing on the device if the overflowed rows got room
    (``relist[0]`` 1, the overflow cleared), else leave the overflow for the host."""
    relist[0] = 0
    if list_overflow[0] == 1:
        list_overflow[0] = 0
        relist[0] = 1
