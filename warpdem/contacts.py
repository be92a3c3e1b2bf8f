"""The contact list of a :class:`~warpdem.State`: its arrays, their layout, growth and spill,
and the launches that rebuild and relist it (:class:`ContactList`).

The layout and the device kernels are described in :mod:`warpdem.kernels.broadphase`. A
:class:`ContactSearch` is what a solver brings to a list: the cell grid, the skin, the pair
scheme, and the counters of the updates it made.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
import warp as wp

from .device_arrays import host_arrays, lane_view, load_host_arrays
from .errors import ConfigError, check_range
from .grid import CellGrid, table_dims
from .kernels.arrays import ContactListArrays
from .kernels.broadphase import (
    MOVER_FRACTION,
    NO_ENTRY,
    REBUILD_ALL,
    ROW_SLICE,
    finish_list_rebuild,
    finish_local_rebuild,
    list_mesh_contacts,
    mark_mesh_candidates,
    move_rows,
    rebuild_contact_list,
    relist_after_spill,
    slice_widths,
    spill_demand,
    spill_room,
    spill_rows,
)
from .kernels.contact_laws import ContactHistory

if TYPE_CHECKING:
    from .model import Model

# The list's arrays are allocated ContactList.headroom above the slots a layout of its rows
# needs (ContactList.fit_rows): the free slots behind the layout are where rows that overflow at
# a rebuild get spill chunks on the device, and later layouts fit in the same arrays (captured
# CUDA graphs hold their addresses). A list starts with CONTACT_HEADROOM; it doubles, up to
# MAX_CONTACT_HEADROOM, when the spill chunks run out again within HEADROOM_WINDOW_STEPS steps
# (ContactList.grow): a cohesive (JKR) pass, whose rows keep growing, then lays its rows out
# a few times instead of tens (on the CPU soil bin of benchmarks/bench_soil_bin.py a JKR pass laid
# them out 21 times at 5 %, 6 at 15 %; a Hertz-Mindlin pass 2-3 times at 5 %).
CONTACT_HEADROOM = 0.05
MAX_CONTACT_HEADROOM = 0.2
HEADROOM_WINDOW_STEPS = 200

# Slots each slice of the rows gets beyond its longest count when the rows are laid out
# (ROW_SPARE), and a spill chunk beyond the longest count of a slice that overflowed
# (SPILL_SPARE): spare slots at a layout cost storage without gaining speed, since in a tool
# pass the rows that overflow are those of the soil the tool works, which the spill chunks take
# on the device (on an H100 at 1 M particles one spare slot per layout ran no faster than none,
# 0.617 against 0.616 ms per step, at 294 against 273 B/particle: the row_spare_1 variant of
# benchmarks/probe_fixed_costs.py).
ROW_SPARE = 0
SPILL_SPARE = 3

# threads per block of the kernels in which only the first few threads work (the particles near
# a tool): small blocks spread those threads over many multiprocessors
SPARSE_BLOCK = 32


def lists_pair(i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Host twin of :func:`warpdem.kernels.broadphase.lists_pair`, elementwise: whether particle
    i (rather than j) lists the pair i-j in a half list -- the lower index when i + j is even,
    the higher when it is odd."""
    i, j = np.asarray(i, np.int64), np.asarray(j, np.int64)
    return np.where((i + j) % 2 == 0, i < j, i > j)


def row_slots(slice_start: np.ndarray, spill: np.ndarray, count: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Particle and slot of each stored entry, in particle order, of rows holding ``count``
    entries in the layout ``slice_start`` with the spill chunks ``spill`` (first slot,
    columns per slice; host, see :func:`warpdem.kernels.broadphase.contact_row`)."""
    i = np.repeat(np.arange(len(count)), count)
    k = np.arange(len(i)) - np.repeat(np.cumsum(count) - count, count)
    s, lane = i // ROW_SLICE, i % ROW_SLICE
    width = (slice_start[s + 1] - slice_start[s]) // ROW_SLICE
    in_slice = slice_start[s] + k * ROW_SLICE + lane
    in_spill = spill[s, 0] + (k - width) * ROW_SLICE + lane
    return i, np.where(k < width, in_slice, in_spill)


def lay_out_rows(count: wp.array, slices: int, spare: int) -> tuple[wp.array, int]:
    """The layout of rows holding ``count`` entries (one per particle) in ``slices`` slices of
    ``ROW_SLICE`` rows, each slice as wide as its longest row and ``spare`` slots
    (:func:`warpdem.kernels.broadphase.slice_widths`): the first slot of each slice (and the end,
    ``slices + 1`` entries) on the device, and the slots in all."""
    dev = count.device
    slots = wp.empty(slices, dtype=wp.int32, device=dev)
    wp.launch(slice_widths, dim=slices, device=dev, inputs=[count, int(spare)], outputs=[slots])
    start = wp.zeros(slices + 1, dtype=wp.int32, device=dev)
    wp.utils.array_scan(slots, start[1:], inclusive=True)
    total = int(start[slices:].numpy()[0])
    if total < 0:  # the int32 sum wrapped
        raise ConfigError(f"rows of more slots than the int32 index range holds ({count.shape[0]} particles)")
    return start, total


class ContactSearch:
    """How a solver lists partners: the cell grid its rebuilds sort the particles into, the
    skin, whether pairs are listed once, the run flag its launches stop, and the counters of the
    list updates it made (device arrays: ``rebuilds`` [all, full rebuilds], ``mesh_relists``
    [all], ``row_spills`` [spill chunks given]; ``layouts``, on the host, the row
    layouts). ``row_spare``: the spare slots of each slice at a layout (``ROW_SPARE``).

    Args:
        model: the model whose particles and boundaries are listed.
        skin: Verlet skin (m), see :class:`warpdem.Solver`.
        pairs_once: a half list (each particle pair listed by one of its particles), else a
            full one.
        running: the solver's run flag (one int32), cleared where the host must grow the list.
    """

    def __init__(self, model: Model, skin: float, pairs_once: bool, running: wp.array) -> None:
        dev = model.device
        n = model.particle_count
        self.model = model
        self.skin = float(skin)
        self.pairs_once = bool(pairs_once)
        self.running = running
        # a mover lists a resting partner as much farther as that one may have moved (broadphase)
        self.grid_cell = 2.0 * model.max_radius + (1.0 + 0.5 * MOVER_FRACTION) * self.skin
        self.grid = CellGrid(n, table_dims(model.initial_particle_q, self.grid_cell, n), dev)
        self.rebuilds = wp.zeros(2, dtype=wp.int32, device=dev)
        self.mesh_relists = wp.zeros(1, dtype=wp.int32, device=dev)
        self.row_spills = wp.zeros(1, dtype=wp.int32, device=dev)
        self.layouts = 0
        self.row_spare = ROW_SPARE


class ContactList:
    """The contact list of one state: every particle's listed partners (particles and
    boundaries alike) with the history of each contact, in rows laid out in slices as
    :mod:`warpdem.kernels.broadphase` describes.

    Arrays (device):

    - ``slice_start`` (int32, slices + 1): the first slot of each slice's rows, and the end;
    - ``spill`` (vec2i, slices): the spill chunk of each slice (first slot, columns; 0 columns
      if none), taken from the free slots from ``spill_end[0]`` on;
    - ``spill_end`` (int32, 1): the first free slot behind the layout and the spill chunks;
    - ``count`` (int32, particles): each row's entries (the true count even above its capacity);
    - ``entry`` (int32, slots): ``partner * 2 + active``, ``NO_ENTRY`` in free slots;
    - ``history`` (:class:`~warpdem.kernels.contact_laws.ContactHistory`, slots): tangential
      spring (m), largest overlap (m), ... of each entry's contact;
    - ``reference_q`` (vec3, particles, m): each particle's position when its row was last built;
    - ``need_rebuild`` (int32, 1): 1 rebuild the rows of the particles that moved, 2 rebuild
      every row (a new list does);
    - ``need_mesh_relist`` (int32, 1): a tool has moved half the skin since its last listing;
    - ``mesh_reference_transform`` (transform, meshes): the tool poses at the last listing;
    - ``mesh_candidates`` (int32): the particles the last listing found near a tool mesh, the
      first ``mesh_candidate_count[0]`` (grown by :meth:`grow` when a listing finds more);
    - ``mesh_candidate_count`` (int32, 1): the candidates the last listing found (the true
      count, even above the length of ``mesh_candidates``).

    Work arrays of an update, not content (:attr:`WORK_ARRAYS`, which :meth:`to_arrays` leaves
    out): ``overflow``
    (int32, 1: some row overflowed, 1, and the spill chunks could not take it, 2), ``relist``
    (int32, 1: redo the listing, the rows have room now), ``spill_slots`` (int64, 1: slots the
    chunks of an overflow need), ``row_extended`` (uint8, particles: rows movers appended to),
    ``relist_mover`` (uint8, particles: movers an overflow left entries out of).

    Scalars: ``half_list`` (each particle pair listed once, by the particle that
    :func:`lists_pair` names, for a solver that evaluates pairs once; else by both),
    ``headroom`` (the free fraction a layout leaves for spill chunks) and ``last_overflow_step``
    (the step at which the spill chunks last ran out).

    Args:
        particle_count: particles listed.
        boundary_count: boundaries (planes, then meshes) that can be partners.
        mesh_count: tool meshes.
        device: the device of the arrays.
        initial_slots: each particle's row until the first rebuild sizes the rows to their
            counts (:meth:`fit_rows`); fewer than the counts, so that the first layout
            allocates the arrays for them rather than keep these.
    """

    #: the device arrays :meth:`to_arrays` returns (the list's content)
    ARRAYS = ("slice_start", "spill", "spill_end", "count", "entry", "history", "reference_q", "need_rebuild",
              "need_mesh_relist", "mesh_reference_transform", "mesh_candidates", "mesh_candidate_count")
    #: the device arrays of an update's work, not content (a checkpoint leaves them out)
    WORK_ARRAYS = ("overflow", "relist", "spill_slots", "row_extended", "relist_mover")
    #: the scalars :meth:`to_arrays` returns, with their types
    SCALARS = (("half_list", bool), ("headroom", float), ("last_overflow_step", int))

    def __init__(self, particle_count: int, boundary_count: int, mesh_count: int, device: wp.context.Device,
                 initial_slots: int = 4) -> None:
        dev = device
        n = int(particle_count)
        self.particle_count = n
        self.boundary_count = int(boundary_count)
        initial_slots = int(check_range("initial_slots", initial_slots, 1, None))
        slices = -(-n // ROW_SLICE)
        start = np.arange(slices + 1, dtype=np.int32) * (initial_slots * ROW_SLICE)
        self.slice_start = wp.array(start, dtype=wp.int32, device=dev)
        self.spill = wp.zeros(slices, dtype=wp.vec2i, device=dev)
        self.spill_end = wp.array([start[-1]], dtype=wp.int32, device=dev)
        self.count = wp.zeros(n, dtype=wp.int32, device=dev)
        self.entry = wp.full(int(start[-1]), NO_ENTRY, dtype=wp.int32, device=dev)
        self.history = wp.zeros(int(start[-1]), dtype=ContactHistory, device=dev)
        self.reference_q = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.need_rebuild = wp.full(1, REBUILD_ALL, dtype=wp.int32, device=dev)
        self.need_mesh_relist = wp.zeros(1, dtype=wp.int32, device=dev)
        nm = max(int(mesh_count), 1)
        self.mesh_reference_transform = wp.array([wp.transform_identity()] * nm, dtype=wp.transform, device=dev)
        self.mesh_candidates = wp.zeros(min(n, 1024) if mesh_count else 0, dtype=wp.int32, device=dev)
        self.mesh_candidate_count = wp.zeros(1, dtype=wp.int32, device=dev)
        self.overflow = wp.zeros(1, dtype=wp.int32, device=dev)
        self.relist = wp.zeros(1, dtype=wp.int32, device=dev)
        self.spill_slots = wp.zeros(1, dtype=wp.int64, device=dev)
        self.row_extended = wp.zeros(n, dtype=wp.uint8, device=dev)
        self.relist_mover = wp.zeros(n, dtype=wp.uint8, device=dev)
        self.half_list = False
        self.headroom = CONTACT_HEADROOM
        self.last_overflow_step = -(2**31)

    @property
    def slices(self) -> int:
        """Slices of ``ROW_SLICE`` rows."""
        return self.slice_start.shape[0] - 1

    @property
    def capacity(self) -> int:
        """Slots of the arrays ``entry`` and ``history`` (laid out, spilled and free)."""
        return self.entry.shape[0]

    def arrays(self) -> ContactListArrays:
        """The rows as the kernels take them (:class:`~warpdem.kernels.arrays.ContactListArrays`;
        made anew for each launch, since a layout may replace the arrays)."""
        rows = ContactListArrays()
        rows.slice_start = self.slice_start
        rows.spill = self.spill
        rows.count = self.count
        rows.entry = self.entry
        rows.history = self.history
        return rows

    # -- checkpoints -------------------------------------------------------------------------
    @classmethod
    def array_names(cls) -> tuple[str, ...]:
        """The names of the entries :meth:`to_arrays` gives (without copying anything)."""
        return cls.ARRAYS + tuple(name for name, _kind in cls.SCALARS)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Host copies of the list's content (:attr:`ARRAYS`, and :attr:`SCALARS` as 0-d
        arrays); :meth:`load_arrays` puts them back bit for bit."""
        return host_arrays(self, self.ARRAYS, self.SCALARS)

    def load_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        """Restore what :meth:`to_arrays` gave, on this list's device (arrays of another size,
        e.g. rows laid out since, are allocated anew). Raises KeyError naming a missing entry."""
        load_host_arrays(self, arrays, self.ARRAYS, self.SCALARS)

    # -- host reading and writing ------------------------------------------------------------
    def entries(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The listed partners on the host: ``(i, partner, active, history)``, one row per
        entry; ``partner >= particle count`` is boundary ``partner - particle count``."""
        n = self.particle_count
        start = self.slice_start.numpy().astype(np.int64)
        spill = self.spill.numpy().astype(np.int64)
        capacity = (np.diff(start) // ROW_SLICE + spill[:, 1])[np.arange(n) // ROW_SLICE]
        count = np.minimum(self.count.numpy(), capacity)
        i, slot = row_slots(start, spill, count)
        e = self.entry.numpy()[slot]
        return i, e >> 1, (e & 1).astype(bool), np.array(self.history.numpy()[slot], copy=True)

    def contacts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The contacts that exist, each once: see :meth:`warpdem.State.contacts`."""
        n = self.particle_count
        i, partner, active, hist = self.entries()
        pair = partner < n
        # the entry of the particle that lists the pair (a full list has both: the lower index's)
        own = lists_pair(i, partner) if self.half_list else i < partner
        once = active & (~pair | own)
        h = np.column_stack([np.asarray(hist["tangential_displacement"], np.float32).reshape(-1, 3),
                             np.asarray(hist["max_overlap"], np.float32).reshape(-1)]) if len(hist) else \
            np.zeros((0, 4), np.float32)
        i, partner, h, pair = i[once].astype(np.int32), partner[once].astype(np.int32), h[once], pair[once]
        # the lower index first, with the spring as it sees it (the other's reversed)
        swap = pair & (i > partner)
        i[swap], partner[swap] = partner[swap], i[swap].copy()
        h[swap, :3] *= -1.0
        return i, partner, h

    def load_contacts(self, i: np.ndarray, partner: np.ndarray, history: np.ndarray) -> None:
        """Start the list from existing contacts: see :meth:`warpdem.State.load_contacts`."""
        n = self.particle_count
        i = np.asarray(i, np.int64).reshape(-1)
        partner = np.asarray(partner, np.int64).reshape(-1)
        history = np.asarray(history, np.float32).reshape(-1, 4)
        if not len(i) == len(partner) == len(history):
            raise ConfigError(f"contacts: {len(i)} particles, {len(partner)} partners and {len(history)} histories: "
                              f"one of each per contact")
        boundaries = max(self.boundary_count, 1)
        if len(i) and (i.min() < 0 or i.max() >= n or partner.min() < 0 or partner.max() >= n + boundaries
                       or np.any((partner < n) & (partner <= i))):
            raise ConfigError(f"contacts: particle indices must be in [0, {n}) and partners in (i, {n + boundaries}) "
                              f"(particles, then boundaries; a particle pair once, the lower index first)")
        pair = partner < n
        rows = np.concatenate([i, partner[pair]])
        partners = np.concatenate([partner, i[pair]])
        mirrored = history[pair].copy()
        mirrored[:, :3] *= -1.0
        hist = np.concatenate([history, mirrored])
        order = np.argsort(rows, kind="stable")
        rows, partners, hist = rows[order], partners[order], hist[order]
        count = np.bincount(rows, minlength=n)
        # slices as wide as their longest rows of these contacts: the solver's first rebuild
        # lays the rows out with room as it lists the other partners
        slices = self.slices
        width = np.zeros(slices * ROW_SLICE, np.int64)
        width[:n] = count
        start = np.concatenate([[0], np.cumsum(width.reshape(slices, ROW_SLICE).max(1) * ROW_SLICE)])
        _rows, slot = row_slots(start, np.zeros((slices, 2), np.int64), count)  # the rows, sorted by particle above
        entry = np.full(start[-1], int(NO_ENTRY), np.int32)
        entry[slot] = partners * 2 + 1
        packed = np.zeros(start[-1], dtype=ContactHistory.numpy_dtype())
        packed["tangential_displacement"][slot] = hist[:, :3]
        packed["max_overlap"][slot] = hist[:, 3]
        dev = self.count.device
        self.slice_start = wp.array(start.astype(np.int32), dtype=wp.int32, device=dev)
        self.entry = wp.array(entry, dtype=wp.int32, device=dev)
        self.history = wp.array(packed, dtype=ContactHistory, device=dev)
        self.count = wp.array(count.astype(np.int32), dtype=wp.int32, device=dev)
        self.spill.zero_()
        self.spill_end.fill_(int(start[-1]))
        self.half_list = False  # both entries written: a solver that evaluates pairs once halves it
        self.need_rebuild.fill_(REBUILD_ALL)

    # -- layout and growth -------------------------------------------------------------------
    def fit_rows(self, spare: int) -> None:
        """Lay the rows out anew for the present counts (the true counts where a row
        overflowed), on the device: each slice as wide as its longest row and ``spare`` slots
        (:func:`warpdem.kernels.broadphase.slice_widths`). The stored entries move with their
        history, spill chunks folded in; those an overflowed row could not hold are not there,
        and the rebuild that is redone after an overflow finds them. The arrays stay where they
        are while the layout fits them with at least half of ``headroom`` free for spill chunks,
        and so do captured graphs; else they are allocated anew, ``headroom`` larger. While it
        runs, a layout holds a second copy of the list (the rows cannot move in place in
        parallel)."""
        dev = self.count.device
        start, total = lay_out_rows(self.count, self.slices, spare)
        capacity = self.capacity
        headroom = self.headroom
        in_place = total * (1.0 + 0.5 * headroom) <= capacity <= total * (1.0 + 2.0 * headroom)
        size = total if in_place else int(total * (1.0 + headroom))
        entry = wp.full(size, NO_ENTRY, dtype=wp.int32, device=dev)
        history = wp.zeros(size, dtype=ContactHistory, device=dev)
        wp.launch(move_rows, dim=self.particle_count, device=dev,
                  inputs=[self.arrays(), start], outputs=[entry, history])
        self.spill.zero_()
        self.spill_end.fill_(total)
        if in_place:
            wp.copy(self.entry, entry, count=total)
            wp.copy(self.history, history, count=total)
            wp.copy(self.slice_start, start)
        else:
            self.slice_start, self.entry, self.history = start, entry, history

    def lay_out(self, search: ContactSearch) -> None:
        """Lay the rows out for the present counts with ``search.row_spare`` spare slots,
        counted in ``search.layouts``."""
        self.fit_rows(search.row_spare)
        search.layouts += 1

    def grow(self, step: int, search: ContactSearch) -> bool:
        """After an update at ``step`` that stopped the run: grow what it overflowed -- the rows
        (laid out anew for the counts found, with twice the headroom if the spill chunks last
        ran out fewer than ``HEADROOM_WINDOW_STEPS`` before) or the mesh-candidate list.
        Returns whether anything grew (the update must then be redone)."""
        grew = False
        if int(self.overflow.numpy()[0]):
            if step - self.last_overflow_step < HEADROOM_WINDOW_STEPS:
                self.headroom = min(2.0 * self.headroom, MAX_CONTACT_HEADROOM)
            self.last_overflow_step = step
            self.lay_out(search)
            self.overflow.zero_()
            grew = True
        candidates = int(self.mesh_candidate_count.numpy()[0])
        if candidates > self.mesh_candidates.size:
            n = self.particle_count
            self.mesh_candidates = wp.zeros(min(n, candidates + candidates // 2), dtype=wp.int32,
                                            device=self.count.device)
            grew = True
        return grew

    def match_scheme(self, pairs_once: bool) -> None:
        """Pairs evaluated once list each pair once (by one of its particles), gathered pairs in
        both rows: a list kept the other way (restored from a checkpoint of the other scheme)
        is relisted in full, a half list first given both entries of every contact."""
        if self.half_list == pairs_once:
            return
        if self.half_list:
            self.load_contacts(*self.contacts())
        self.half_list = bool(pairs_once)
        self.need_rebuild.fill_(REBUILD_ALL)

    # -- device launches (capturable) --------------------------------------------------------
    def rebuild_launches(self, search: ContactSearch, particle_sphere: wp.array, mesh_transform: wp.array) -> None:
        """Rebuild the rows in place on the device, of the movers or of every particle as
        ``need_rebuild`` asks: existing contacts keep their history. Rows that overflow get
        spill chunks and the rebuild is redone on the device; if the chunks' slots run out, or
        the mesh candidates overflow, the run is stopped for the host to grow the storage
        (:meth:`grow`)."""
        model = search.model
        search.grid.build(particle_sphere, model.particle_world, search.grid_cell)
        self._list_launches(search, particle_sphere, mesh_transform, flagged_only=False)
        wp.capture_if(self.overflow, on_true=lambda: self.spill_and_relist(
            search, lambda: self._list_launches(search, particle_sphere, mesh_transform, flagged_only=True)))
        self._finish_launch(search, mesh_transform, search.rebuilds)

    def mesh_relist_launches(self, search: ContactSearch, particle_sphere: wp.array,
                             mesh_transform: wp.array) -> None:
        """Relist the tool meshes alone in place on the device, when the tools have moved but
        no particle has: particle and plane entries, and existing mesh entries with their
        history, stay. Rows that overflow get spill chunks and the relist is redone, as after a
        rebuild."""
        self._list_mesh_launches(search, particle_sphere, mesh_transform, mark=True)
        wp.capture_if(self.overflow, on_true=lambda: self.spill_and_relist(
            search, lambda: self._list_mesh_launches(search, particle_sphere, mesh_transform, mark=False)))
        self._finish_launch(search, mesh_transform, search.mesh_relists)

    def spill_and_relist(self, search: ContactSearch, relist: Callable[[], None]) -> None:
        """After a listing that overflowed some rows: spill chunks for them, then ``relist()``
        on the device, unless the chunks' slots ran out (the host then lays the rows out)."""
        dev = self.count.device
        slices = self.slices
        wp.launch(spill_demand, dim=slices, device=dev, inputs=[self.arrays(), SPILL_SPARE],
                  outputs=[self.spill_slots])
        wp.launch(spill_room, dim=1, device=dev, inputs=[self.spill_end, self.capacity],
                  outputs=[self.spill_slots, self.overflow])
        wp.launch(spill_rows, dim=slices, device=dev, inputs=[self.arrays(), SPILL_SPARE, self.overflow],
                  outputs=[self.spill_end, search.row_spills])
        wp.launch(relist_after_spill, dim=1, device=dev, inputs=[self.overflow], outputs=[self.relist])
        wp.capture_if(self.relist, on_true=relist)

    def _list_launches(self, search: ContactSearch, particle_sphere: wp.array, mesh_transform: wp.array,
                       flagged_only: bool) -> None:
        """List every partner of the movers (or of all, as ``need_rebuild`` asks) in the grid
        built for them, then the tool meshes; ``flagged_only``: of the movers that an overflow
        left with entries missing alone (the listing redone after spill chunks)."""
        model = search.model
        grid = search.grid
        move_limit_sq = (0.5 * MOVER_FRACTION * search.skin) ** 2
        wp.launch(
            rebuild_contact_list, dim=model.particle_count, device=model.device,
            inputs=[grid.sorted_particles, grid.sorted_sphere, grid.bucket_start, grid.bucket_count, grid.dims,
                    search.grid_cell, particle_sphere, self.reference_q, model.particle_inv_mass,
                    model.particle_body, model.particle_world, model.max_radius, search.skin,
                    self.need_rebuild, move_limit_sq, model.plane_point, model.plane_normal, model.plane_world,
                    int(search.pairs_once), int(flagged_only), self.arrays()],
            outputs=[self.overflow, self.row_extended, self.relist_mover],
        )
        particle_q = _centres(particle_sphere)
        wp.launch(finish_local_rebuild, dim=model.particle_count, device=model.device,
                  inputs=[particle_q, self.need_rebuild, move_limit_sq, self.arrays(), self.overflow],
                  outputs=[self.reference_q, self.row_extended])
        self._list_mesh_launches(search, particle_sphere, mesh_transform, mark=not flagged_only)

    def _finish_launch(self, search: ContactSearch, mesh_transform: wp.array, counter: wp.array) -> None:
        wp.launch(finish_list_rebuild, dim=1, device=search.model.device,
                  inputs=[self.overflow, self.mesh_candidate_count, self.mesh_candidates.size],
                  outputs=[self.need_rebuild, self.need_mesh_relist, search.running, counter])
        wp.copy(self.mesh_reference_transform, mesh_transform)

    def _list_mesh_launches(self, search: ContactSearch, particle_sphere: wp.array, mesh_transform: wp.array,
                            mark: bool) -> None:
        """List the tool meshes: with ``mark``, mark the particles near each tool (the
        candidates; a listing redone at the same positions keeps them), then the BVH pass over
        them appends the meshes within reach."""
        model = search.model
        if not model.mesh_count:
            return  # no candidates: their count stays 0
        particle_q = _centres(particle_sphere)
        if mark:
            self.mesh_candidate_count.zero_()
            wp.launch(
                mark_mesh_candidates, dim=model.particle_count, device=model.device,
                inputs=[particle_q, model.particle_radius, model.particle_inv_mass, model.particle_world,
                        search.skin, model.mesh_world, model.mesh_lower, model.mesh_upper, mesh_transform],
                outputs=[self.mesh_candidates, self.mesh_candidate_count],
            )
        wp.launch(
            list_mesh_contacts, dim=self.mesh_candidates.size, device=model.device, block_dim=SPARSE_BLOCK,
            inputs=[self.mesh_candidates, self.mesh_candidate_count, particle_q, model.particle_radius,
                    model.particle_world, search.skin, model.plane_count, model.mesh_id, model.mesh_world,
                    model.mesh_lower, model.mesh_upper, mesh_transform, self.arrays()],
            outputs=[self.overflow],
        )


def _centres(particle_sphere: wp.array) -> wp.array:
    """The particle centres (m): a view of the positions-and-radii array."""
    return lane_view(particle_sphere, 0, wp.vec3)
