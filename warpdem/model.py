"""Model (static device data) and State (what changes), as built by :class:`ModelBuilder`."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from .errors import ConfigError, check_range
from .kernels.bonds import BondState
from .kernels.broadphase import (
    NO_ENTRY,
    REBUILD_ALL,
    ROW_SLICE,
    move_rows,
    slice_widths,
)
from .kernels.contact_laws import ContactHistory
from .materials import Interaction, Material

# the contact list's arrays are allocated State.contact_headroom above the slots a layout of its
# rows needs (State.fit_rows): the free slots behind the layout are where rows that overflow at a
# rebuild get spill chunks on the device, and later layouts fit in the same arrays (captured
# CUDA graphs hold their addresses). A state starts with CONTACT_HEADROOM; the solver doubles it,
# up to MAX_CONTACT_HEADROOM, when the spill chunks run out soon after the last time they did
# (Solver._grow_list): on the CPU soil bin a JKR pass laid the rows out 21 times at 5 %, 6 at 15 %,
# while a Hertz-Mindlin pass lays them out 2-3 times (docs/benchmarks.md, "Session 19")
CONTACT_HEADROOM = 0.05
MAX_CONTACT_HEADROOM = 0.2


def _row_slots(slice_start: np.ndarray, spill: np.ndarray, count: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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


def lane_view(packed: wp.array, lane: int, dtype) -> wp.array:
    """A view of ``packed`` (a whole ``wp.vec4`` array) that reads and writes, from float ``lane``
    of each 16-byte element on, a ``dtype`` (a scalar, or ``wp.vec3`` from lane 0)."""
    n = packed.shape[0]
    if n == 0:
        return wp.zeros(0, dtype=dtype, device=packed.device)
    view = wp.array(ptr=packed.ptr + 4 * lane, shape=(n,), strides=(16,), dtype=dtype, device=packed.device)
    view._ref = packed  # as Warp's own views do: the view keeps its storage alive
    return view


def lists_pair(i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Host twin of :func:`warpdem.kernels.broadphase.lists_pair`, elementwise: whether particle
    i (rather than j) lists the pair i-j in a half list -- the lower index when i + j is even,
    the higher when it is odd."""
    i, j = np.asarray(i, np.int64), np.asarray(j, np.int64)
    return np.where((i + j) % 2 == 0, i < j, i > j)


@dataclass
class MotionSegment:
    """From ``start`` (s) until the next segment the body moves with ``linear_velocity`` (m/s)
    and rotates about its own origin with world-frame ``angular_velocity`` (rad/s)."""

    start: float
    linear_velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    angular_velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)


def rayleigh_time_step(radius: float, density: float, shear_modulus: float, poisson_ratio: float) -> float:
    """Rayleigh time step pi R sqrt(rho/G) / (0.1631 nu + 0.8766) (s) of a particle of radius R (m)."""
    return math.pi * radius * math.sqrt(density / shear_modulus) / (0.1631 * poisson_ratio + 0.8766)


class Model:
    """Everything that does not change during a run, on one device.

    Particle arrays (length ``particle_count``): ``particle_properties`` (radius (m), inverse mass
    (1/kg, 0 for fixed particles), inverse inertia (1/(kg m^2)) and the material id's bits, one
    16-byte vector each, see :mod:`warpdem.kernels.packed`), read one by one through the views
    ``particle_radius``, ``particle_inv_mass``, ``particle_inv_inertia``, ``particle_material``;
    ``particle_world`` (independent world, see :meth:`ModelBuilder.add_builder`).
    ``pair_params`` is the num_materials^2 interaction table.
    Boundaries: planes (``plane_point``, ``plane_normal`` (unit, into the domain),
    ``plane_material``) and rigid meshes (``meshes``, ``mesh_id``, ``mesh_material`` and their
    prescribed motion: ``mesh_motion`` as given, ``mesh_paths`` on the device); each boundary
    touches only the particles of its world (``plane_world``, ``mesh_world``). Boundary ids:
    planes first, then meshes.
    """

    def __init__(self) -> None:
        self.device: wp.context.Device | None = None
        self.gravity = wp.vec3(0.0, 0.0, -9.81)
        self.materials: list[Material] = []
        self.interactions: dict[tuple[int, int], Interaction] = {}
        self.restitution_model = "exact"
        self.particle_count = 0
        self.particle_properties: wp.array | None = None
        self.plane_count = 0
        self.mesh_count = 0
        self.meshes: list[wp.Mesh] = []
        self.initial_particle_q: np.ndarray | None = None
        self.initial_particle_qd: np.ndarray | None = None
        self.initial_particle_omega: np.ndarray | None = None
        # on the host, read by analysis and writers only: mass (kg), layer/tracer tag
        self.particle_mass: np.ndarray | None = None
        self.particle_tag: np.ndarray | None = None
        self.rayleigh_time_step = math.inf
        # s: 2/omega of the stiffest resting contact (cohesive laws, bonds); inf if none has a spring at rest
        self.critical_time_step = math.inf
        self.max_radius = 0.0
        self.min_radius = 0.0
        self.max_tension_range = 0.0  # m: how far beyond touching a cohesive contact can reach
        self.body_count = 0
        self.body_templates: list[str] = []
        self.world_count = 1

    @property
    def bonded(self) -> bool:
        """Whether any material pair has bond parameters (bonds can be formed)."""
        return any(it.bonded for it in self.interactions.values())

    @property
    def boundary_count(self) -> int:
        return self.plane_count + self.mesh_count

    @property
    def particle_radius(self) -> wp.array:
        """Radius of each particle (m): a view of ``particle_properties``."""
        return lane_view(self.particle_properties, 0, float)

    @property
    def particle_inv_mass(self) -> wp.array:
        """Inverse mass of each particle (1/kg, 0 for fixed particles): a view of ``particle_properties``."""
        return lane_view(self.particle_properties, 1, float)

    @property
    def particle_inv_inertia(self) -> wp.array:
        """Inverse moment of inertia of each particle (1/(kg m^2)): a view of ``particle_properties``."""
        return lane_view(self.particle_properties, 2, float)

    @property
    def particle_material(self) -> wp.array:
        """Material id of each particle: a view of ``particle_properties``."""
        return lane_view(self.particle_properties, 3, wp.int32)

    def state(self) -> State:
        """A new :class:`State` at the builder's initial conditions."""
        return State(self)

    def describe(self) -> dict:
        """JSON-ready record of every physical setting of this model (what was switched on)."""
        names = [m.name for m in self.materials]
        return {
            "gravity_m_per_s2": [float(g) for g in self.gravity],
            "restitution_model": self.restitution_model,
            "materials": [
                {
                    "name": m.name,
                    "density_kg_per_m3": m.density,
                    "poisson_ratio": m.poisson_ratio,
                    "shear_modulus_Pa": m.shear_modulus,
                    "youngs_modulus_Pa": m.youngs_modulus,
                }
                for m in self.materials
            ],
            "interactions": [
                {
                    "materials": [names[a], names[b]],
                    "law": it.law,
                    "restitution": it.restitution,
                    "static_friction": it.static_friction,
                    "rolling_friction": it.rolling_friction,
                    "rolling_model": "constant_directional_torque_relative",
                    **it.params,
                }
                for (a, b), it in sorted(self.interactions.items())
                if a <= b
            ],
            "particle_count": self.particle_count,
            "world_count": self.world_count,
            "multi_sphere_bodies": self.body_count,
            "multi_sphere_templates": self.body_templates,
            "plane_count": self.plane_count,
            "mesh_count": self.mesh_count,
            "rayleigh_time_step_s": self.rayleigh_time_step,
            "critical_time_step_s": None if math.isinf(self.critical_time_step) else self.critical_time_step,
        }


class State:
    """What changes during a run.

    Particles: ``particle_sphere`` (centre, m, and radius, m, in one 16-byte vector, so that the
    pair kernel reads a partner's in one load: the radius is the model's, copied when the state
    is made), read and written as positions through its view ``particle_q`` (m);
    ``particle_qd`` (m/s), ``particle_omega`` (rad/s),
    ``particle_wrench`` (force, N, and torque, N m, side by side: particle i's at 2i and 2i + 1;
    ``particle_f`` and ``particle_torque`` are its even and odd entries). Contacts: the contact
    list (``contact_count``, ``contact``, ``contact_history``, in rows laid out by
    ``contact_slice_start``, with the spill chunks ``contact_spill`` of rows that outgrew their
    slices since, taken from the free slots from ``contact_spill_end[0]`` on, as
    :mod:`warpdem.kernels.broadphase` describes, as are the entries) holding particle and
    boundary partners alike, ``reference_q``, each particle's position when its list was last
    built, ``mesh_reference_transform``, the tool poses at the last build or mesh relist,
    ``mesh_candidates`` (the first ``mesh_candidate_count[0]`` entries: the particles that listing
    found near a tool mesh), ``need_rebuild`` (device flag: 1 rebuild the lists of the particles
    that moved, 2 rebuild every list, as until the list is first built) and ``need_mesh_relist``
    (device flag: a tool has moved half the skin since its last listing). Bonds: rows laid out
    as the contact list's (``bond_slice_start``, ``bond_count``, ``bond`` entries of partner and
    intact bit, ``bond_state``; each bond held once, by the particle that lists the pair, or by
    both, ``bonds_once``; empty until :meth:`Solver.form_bonds`, see
    :mod:`warpdem.kernels.bonds`) and ``bond_broken_count`` (bonds broken so far, on the device).
    Multi-sphere bodies: ``body_q`` (centre of mass, m), ``body_rot`` (principal frame to world),
    ``body_qd`` (m/s), ``body_angular_momentum`` (kg m^2/s, world), ``body_omega`` (rad/s, derived),
    ``body_f``, ``body_torque`` (N, N m about the centre of mass, last step). Boundaries: pose and
    velocity of each mesh at ``time``, and the force (N) and torque (N m, about the boundary's
    origin) the particles exert on each boundary during the last step (``boundary_force``,
    ``boundary_torque``).
    """

    def __init__(self, model: Model, initial_slots: int = 4) -> None:
        """``initial_slots``: each particle's row of the contact list until the first build
        sizes the rows to their counts (:meth:`fit_rows`); fewer than the counts, so that the
        first layout allocates the arrays for them rather than keep these."""
        dev = model.device
        n = model.particle_count
        self.time = 0.0
        self.step_count = 0
        sphere = np.zeros((n, 4), np.float32)
        sphere[:, :3] = model.initial_particle_q
        sphere[:, 3] = model.particle_radius.numpy()
        self.particle_sphere = wp.array(sphere, dtype=wp.vec4, device=dev)
        self.particle_qd = wp.array(model.initial_particle_qd, dtype=wp.vec3, device=dev)
        self.particle_omega = wp.array(model.initial_particle_omega, dtype=wp.vec3, device=dev)
        # force and torque side by side, so that one atomic adds both (kernels.contact.add_wrench)
        self.particle_wrench = wp.zeros(2 * n, dtype=wp.vec3, device=dev)
        self.reference_q = wp.zeros(n, dtype=wp.vec3, device=dev)
        initial_slots = int(check_range("initial_slots", initial_slots, 1, None))
        slices = -(-n // ROW_SLICE)
        start = np.arange(slices + 1, dtype=np.int32) * (initial_slots * ROW_SLICE)
        self.contact_slice_start = wp.array(start, dtype=wp.int32, device=dev)
        self.contact_spill = wp.zeros(slices, dtype=wp.vec2i, device=dev)
        self.contact_spill_end = wp.array([start[-1]], dtype=wp.int32, device=dev)
        self.contact_count = wp.zeros(n, dtype=wp.int32, device=dev)
        self.contact = wp.full(int(start[-1]), NO_ENTRY, dtype=wp.int32, device=dev)
        self.contact_history = wp.zeros(int(start[-1]), dtype=ContactHistory, device=dev)
        self.contact_headroom = CONTACT_HEADROOM  # the free fraction a layout leaves for spill chunks
        self.last_overflow_step = -(2**31)  # the step at which the spill chunks last ran out
        self.need_rebuild = wp.full(1, REBUILD_ALL, dtype=wp.int32, device=dev)
        # each particle pair listed once, by one of its particles (a solver that evaluates pairs
        # once; see lists_pair), or by both (one that gathers them)
        self.half_list = False
        self.need_mesh_relist = wp.zeros(1, dtype=wp.int32, device=dev)
        # particles the last build found near a tool mesh (the first mesh_candidate_count[0]);
        # the solver grows the list when a build finds more
        self.mesh_candidates = wp.zeros(min(n, 1024) if model.mesh_count else 0, dtype=wp.int32, device=dev)
        self.mesh_candidate_count = wp.zeros(1, dtype=wp.int32, device=dev)
        nb = max(model.boundary_count, 1)
        self.boundary_force = wp.zeros(nb, dtype=wp.vec3, device=dev)
        self.boundary_torque = wp.zeros(nb, dtype=wp.vec3, device=dev)
        nm = max(model.mesh_count, 1)
        self.mesh_transform = wp.array([wp.transform_identity()] * nm, dtype=wp.transform, device=dev)
        self.mesh_reference_transform = wp.array([wp.transform_identity()] * nm, dtype=wp.transform, device=dev)
        self.mesh_linear_velocity = wp.zeros(nm, dtype=wp.vec3, device=dev)
        self.mesh_angular_velocity = wp.zeros(nm, dtype=wp.vec3, device=dev)
        # bonds: formed by Solver.form_bonds, then only ever broken
        self.bond_slice_start = wp.zeros(0, dtype=wp.int32, device=dev)  # their rows' layout
        self.bond_count = wp.zeros(0, dtype=wp.int32, device=dev)  # one per particle once bonds form
        self.bond = wp.zeros(0, dtype=wp.int32, device=dev)  # entries: partner, intact bit
        self.bond_state = wp.zeros(0, dtype=BondState, device=dev)
        self.bonds_once = True  # each bond held by one particle (else by both)
        self.bond_broken_count = wp.zeros(1, dtype=wp.int32, device=dev)
        # rigid multi-sphere bodies (their component spheres are particles above)
        nb = model.body_count
        init = model.initial_body
        self.body_q = wp.array(init["q"], dtype=wp.vec3, device=dev)
        self.body_rot = wp.array(init["rot"], dtype=wp.quat, device=dev)
        self.body_qd = wp.array(init["qd"], dtype=wp.vec3, device=dev)
        self.body_angular_momentum = wp.array(init["angular_momentum"], dtype=wp.vec3, device=dev)
        self.body_omega = wp.array(init["omega"], dtype=wp.vec3, device=dev)
        self.body_f = wp.zeros(nb, dtype=wp.vec3, device=dev)
        self.body_torque = wp.zeros(nb, dtype=wp.vec3, device=dev)

    def contact_list(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The listed partners on the host: ``(i, partner, active, history)``, one row per
        entry; ``partner >= particle count`` is boundary ``partner - particle count``."""
        n = self.particle_q.shape[0]
        start = self.contact_slice_start.numpy().astype(np.int64)
        spill = self.contact_spill.numpy().astype(np.int64)
        capacity = (np.diff(start) // ROW_SLICE + spill[:, 1])[np.arange(n) // ROW_SLICE]
        count = np.minimum(self.contact_count.numpy(), capacity)
        i, slot = _row_slots(start, spill, count)
        e = self.contact.numpy()[slot]
        return i, e >> 1, (e & 1).astype(bool), np.array(self.contact_history.numpy()[slot], copy=True)

    def fit_rows(self, spare: int) -> None:
        """Lay the contact list's rows out anew for the present counts (the true counts where a
        row overflowed), on the device: each slice as wide as its longest row and ``spare``
        slots (:func:`warpdem.kernels.broadphase.slice_widths`). The stored entries move with their history,
        spill chunks folded in; those an overflowed row could not hold are not there, and the
        rebuild that is redone after an overflow finds them. The arrays stay where they are while
        the layout fits them with at least half of ``contact_headroom`` free for spill chunks, and
        so do captured graphs; else they are allocated anew, ``contact_headroom`` larger. While it
        runs, a layout holds a second copy of the list (the rows cannot move in place in parallel)."""
        dev = self.particle_q.device
        n = self.particle_q.shape[0]
        start, total = lay_out_rows(self.contact_count, self.contact_slice_start.shape[0] - 1, spare)
        capacity = self.contact.shape[0]
        headroom = self.contact_headroom
        in_place = total * (1.0 + 0.5 * headroom) <= capacity <= total * (1.0 + 2.0 * headroom)
        size = total if in_place else int(total * (1.0 + headroom))
        contact = wp.full(size, NO_ENTRY, dtype=wp.int32, device=dev)
        history = wp.zeros(size, dtype=ContactHistory, device=dev)
        wp.launch(move_rows, dim=n, device=dev,
                  inputs=[self.contact_slice_start, self.contact_spill, self.contact, self.contact_history, start],
                  outputs=[self.contact_count, contact, history])
        self.contact_spill.zero_()
        self.contact_spill_end.fill_(total)
        if in_place:
            wp.copy(self.contact, contact, count=total)
            wp.copy(self.contact_history, history, count=total)
            wp.copy(self.contact_slice_start, start)
        else:
            self.contact_slice_start, self.contact, self.contact_history = start, contact, history

    def contacts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The contacts that exist, each once, on the host: ``(i, partner, history)`` with
        ``i < partner`` for particle pairs (history as particle i sees it: the tangential
        spring (m) and the largest overlap (m), shape (m, 4)); ``partner >= particle count`` is
        boundary ``partner - particle count``. Whichever way the solver evaluates pairs (both
        entries of a pair in contact, or only that of the particle that lists it), this is the
        same set."""
        n = self.particle_q.shape[0]
        i, partner, active, hist = self.contact_list()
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
        """Start the contact list from existing contacts, as :meth:`contacts` gives them (each
        once; for a particle pair the lower index first): both entries of a pair are written,
        the partner's with the tangential spring reversed, as the two particles of a pair see
        it. The next step's full rebuild keeps them with their history and lists every other
        partner. A bed settled under friction holds its weight partly by these springs: restarted
        without them it slumps until they have grown again."""
        n = self.particle_q.shape[0]
        i = np.asarray(i, np.int64).reshape(-1)
        partner = np.asarray(partner, np.int64).reshape(-1)
        history = np.asarray(history, np.float32).reshape(-1, 4)
        if not len(i) == len(partner) == len(history):
            raise ConfigError(f"contacts: {len(i)} particles, {len(partner)} partners and {len(history)} histories: "
                              f"one of each per contact")
        boundaries = self.boundary_force.shape[0]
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
        slices = self.contact_slice_start.shape[0] - 1
        width = np.zeros(slices * ROW_SLICE, np.int64)
        width[:n] = count
        start = np.concatenate([[0], np.cumsum(width.reshape(slices, ROW_SLICE).max(1) * ROW_SLICE)])
        _rows, slot = _row_slots(start, np.zeros((slices, 2), np.int64), count)  # the rows, sorted by particle above
        entry = np.full(start[-1], int(NO_ENTRY), np.int32)
        entry[slot] = partners * 2 + 1
        packed = np.zeros(start[-1], dtype=ContactHistory.numpy_dtype())
        packed["tangential_displacement"][slot] = hist[:, :3]
        packed["max_overlap"][slot] = hist[:, 3]
        dev = self.particle_q.device
        self.contact_slice_start = wp.array(start.astype(np.int32), dtype=wp.int32, device=dev)
        self.contact = wp.array(entry, dtype=wp.int32, device=dev)
        self.contact_history = wp.array(packed, dtype=ContactHistory, device=dev)
        self.contact_count = wp.array(count.astype(np.int32), dtype=wp.int32, device=dev)
        self.contact_spill.zero_()
        self.contact_spill_end.fill_(int(start[-1]))
        self.half_list = False  # both entries written: a solver that evaluates pairs once halves it
        self.need_rebuild.fill_(REBUILD_ALL)

    @property
    def particle_q(self) -> wp.array:
        """Position of each particle's centre (m): a view of ``particle_sphere``."""
        return lane_view(self.particle_sphere, 0, wp.vec3)

    @property
    def particle_f(self) -> wp.array:
        """Force on each particle in the last step (N): a view of ``particle_wrench``."""
        return self.particle_wrench[0::2]

    @property
    def particle_torque(self) -> wp.array:
        """Torque on each particle about its centre in the last step (N m): a view of
        ``particle_wrench``."""
        return self.particle_wrench[1::2]

    @property
    def bond_total(self) -> int:
        """Bonds formed (intact or broken)."""
        held = int(self.bond_count.numpy().sum())
        return held if self.bonds_once else held // 2

    def bond_list(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The bonds on the host as their particles hold them: ``(i, partner, intact, state)``,
        one row per held bond (each bond once, or twice when both particles hold it,
        ``bonds_once``)."""
        start = self.bond_slice_start.numpy().astype(np.int64)
        i, slot = _row_slots(start, np.zeros((max(len(start) - 1, 0), 2), np.int64), self.bond_count.numpy())
        e = self.bond.numpy()[slot]
        return i, e >> 1, (e & 1).astype(bool), np.array(self.bond_state.numpy()[slot], copy=True)

    @property
    def bonds_broken(self) -> int:
        """Bonds broken so far."""
        return int(self.bond_broken_count.numpy()[0])

    def mesh_force(self, model: Model) -> np.ndarray:
        """Force (N) the particles exert on each mesh during the last step, shape (meshes, 3)."""
        return self.boundary_force.numpy()[model.plane_count : model.boundary_count]

    def mesh_torque(self, model: Model) -> np.ndarray:
        """Torque (N m) on each mesh about its origin during the last step, shape (meshes, 3)."""
        return self.boundary_torque.numpy()[model.plane_count : model.boundary_count]
