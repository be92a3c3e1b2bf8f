"""Solver: advances a :class:`State` of a :class:`Model` step by step.

Every decision inside a step is taken on the device: whether the contact list needs a rebuild
(some particle moved half the skin) or only its tool-mesh entries a relist (a tool moved half
the skin), whether the list overflowed its storage, whether
the state stayed finite. :meth:`Solver.advance` can therefore run many steps without reading
anything back; on CUDA it replays captured CUDA graphs whose rebuild is a conditional node. The
host looks at the device flags once per call (and grows the storage or raises, as needed).
"""
from __future__ import annotations

import math
import time as _time

import numpy as np
import warp as wp

from .contacts import SPARSE_BLOCK, ContactSearch, lay_out_rows
from .device_arrays import host_arrays, load_host_arrays
from .errors import ConfigError, SimulationError, check_range
from .kernels import bodies as body_kernels
from .kernels import bonds as bond_kernels
from .kernels.arrays import ContactListArrays, ParticleArrays, particle_arrays
from .kernels.broadphase import REBUILD_ALL, REBUILD_MOVERS
from .kernels.contact import (
    CONTACT_KERNEL_BLOCK,
    REACTION_BUCKETS,
    add_candidate_wrenches,
    contact_kernel,
    mesh_contact_kernel,
    sum_boundary_reactions,
)
from .kernels.integration import (
    advance_clock,
    boundary_kinematics,
    integrate_particles,
    list_updates_wanted,
    move_tools,
    zero_wrench,
)
from .materials import CONTACT_LAWS
from .model import Model, State


class BoundaryLog:
    """Device buffers for the force (N) and torque (N m) on every boundary at every step of one
    :meth:`Solver.advance` call (row k = the k-th step of the call), read once afterwards."""

    def __init__(self, model: Model, capacity: int) -> None:
        nb = max(model.boundary_count, 1)
        self.capacity = int(check_range("boundary log capacity", capacity, 1, None))
        self.force = wp.zeros((self.capacity, nb), dtype=wp.vec3, device=model.device)
        self.torque = wp.zeros((self.capacity, nb), dtype=wp.vec3, device=model.device)


def default_skin(min_radius: float, tension_range: float = 0.0) -> float:
    """The contact skin (m) a :class:`Solver` takes unless given one: half the smallest particle
    radius ``min_radius`` (m), or 1.5 x the longest reach of a cohesive contact beyond touching
    ``tension_range`` (m) if longer, so that a contact in tension stays listed."""
    return max(0.5 * min_radius, 1.5 * tension_range)


class Solver:
    """Explicit DEM solver: contact list, contact forces, symplectic Euler.

    Args:
        model: the finalized model.
        skin: Verlet skin (m): partners closer than R_i + R_j + skin (a boundary: R_i + skin)
            are listed; the list is rebuilt once any particle or any point of a tool has moved
            skin/2 since the last build, so no contact is missed; a tool that has moved skin/2
            while no particle has only relists the tool meshes (see
            :mod:`warpdem.kernels.broadphase`). Default 0.5 x the smallest
            radius (at least 1.5 x the reach of cohesive contacts).
        max_rayleigh_fraction: the largest allowed dt as a fraction of the Rayleigh time step
            (EDEM recommends 0.2-0.4). Default 0.4.
        max_critical_fraction: the largest allowed dt as a fraction of the model's
            ``critical_time_step`` (2/omega of its stiffest resting contact: JKR, hysteretic
            springs, bonds; the Rayleigh step does not see them). Default 0.25: a 20 000-particle
            JKR bed (gamma 5.5 J/m^2) came to rest at 0.33 of it; at 0.41 its spin no longer
            decayed, and at 0.49 it churned (benchmarks/probe_time_step.py; docs/physics.md,
            "The critical time step").
        use_graph: replay captured graphs in :meth:`advance` (default: on CUDA devices whose
            driver supports conditional graph nodes). Results are identical either way. On the
            CPU, asked for, Warp records and replays the same graph (with its conditional
            nodes): slower than plain launches there, but it lets the CPU run the graph path.
        gather_pairs: every particle evaluates all its pairs and writes only itself (each pair
            twice, no atomics, a full contact list): on a GPU a run then repeats bit for bit.
            Default False: each pair is evaluated once, by the one of its particles that alone
            lists it (the lower index when i + j is even, else the higher, which balances the
            rows; a half list: about half the contact storage) and adds the partner's force and torque
            with atomics (on the CPU, where a launch runs on one thread, plain additions). On a
            GPU that is faster and lighter (1.28x, 273 against 356 B/particle at 1 M particles,
            soil-bin profile on an H200, benchmarks/profile_step.py), but its atomic sums vary in order,
            so two runs agree to rounding only and then drift apart, as granular flows do; pass
            True where a GPU run must repeat exactly. The two agree to rounding; a state listed
            the other way is relisted at the next step, contacts kept.
        local_rebuild: once some particle has moved half the skin, rebuild only the lists of the
            particles that have moved ``MOVER_FRACTION`` of that (which also write themselves
            into their resting partners' lists), see :mod:`warpdem.kernels.broadphase`; False
            rebuilds every list each time. Default on: a tool pass moves few of a bed's
            particles. Both keep every touching pair listed.
        velocity_damping: rate (1/s) at which the velocity and angular velocity of every free
            particle and body decay, by exp(-velocity_damping dt) after each step's position
            update (fixed particles keep theirs): a numerical damping that brings a bed to rest
            sooner while it settles. Default 0 (none): a pass is never damped.
        profile: synchronise after each phase and accumulate wall time per phase in ``timings``
            (s) -- for benchmarks only; it turns graphs off and slows CUDA runs.
    """

    PHASES = ("broadphase", "contact", "integration")
    GRAPH_STEPS = 16  # steps per captured graph (remainders replay a one-step graph)

    def __init__(
        self,
        model: Model,
        skin: float | None = None,
        max_rayleigh_fraction: float = 0.4,
        max_critical_fraction: float = 0.25,
        use_graph: bool | None = None,
        gather_pairs: bool = False,
        local_rebuild: bool = True,
        velocity_damping: float = 0.0,
        profile: bool = False,
    ) -> None:
        self.model = model
        dev = model.device
        # a cohesive contact stays listed while in tension only if the skin covers its reach
        reach = model.max_tension_range
        if skin is None:
            skin = default_skin(model.min_radius, reach)
        else:
            skin = check_range("skin", skin, reach, None, False, unit="m")
        self.max_rayleigh_fraction = check_range("max_rayleigh_fraction", max_rayleigh_fraction, 0.0, 1.0, False)
        self.max_critical_fraction = check_range("max_critical_fraction", max_critical_fraction, 0.0, 1.0, False)
        self.velocity_damping = check_range("velocity_damping", velocity_damping, 0.0, None, unit="1/s")
        self.profile = profile
        self.local_rebuild = bool(local_rebuild)
        self.timings = {k: 0.0 for k in self.PHASES}
        n = model.particle_count
        if use_graph is None:
            use_graph = dev.is_cuda and wp.is_conditional_graph_supported()
        self.use_graph = bool(use_graph)
        self._dt_checked: float | None = None  # the last dt that passed check_time_step
        # device flags and counters (one int32 each: conditional graph nodes read element 0)
        self._running = wp.ones(1, dtype=wp.int32, device=dev)
        self._do_rebuild = wp.zeros(1, dtype=wp.int32, device=dev)
        self._do_mesh_relist = wp.zeros(1, dtype=wp.int32, device=dev)
        self._first_bad = wp.full(1, n, dtype=wp.int32, device=dev)
        self._steps = wp.zeros(1, dtype=wp.int32, device=dev)
        # the cell grid, skin and pair scheme the contact list is updated with, and its counters
        self.search = ContactSearch(model, skin, not gather_pairs, self._running)
        self._clock = wp.zeros(1, dtype=wp.float64, device=dev)
        nb = max(model.boundary_count, 1)
        self._reaction_force = wp.zeros(nb * REACTION_BUCKETS, dtype=wp.vec3, device=dev)
        self._reaction_torque = wp.zeros(nb * REACTION_BUCKETS, dtype=wp.vec3, device=dev)
        self._no_log = wp.zeros((0, nb), dtype=wp.vec3, device=dev)  # a log of no rows: nothing recorded
        self._graphs: dict = {}
        self._log: BoundaryLog | None = None
        laws = frozenset(CONTACT_LAWS[it.law] for it in model.interactions.values())
        self._contact_kernel = contact_kernel(laws, self._pairs_once)
        self._mesh_contact_kernel = mesh_contact_kernel(laws) if model.mesh_count else None
        # the mesh pass's forces on its candidates (sized as ContactList.mesh_candidates), and on CUDA
        # the stream it runs on beside the pair kernel (a fork and a join in captured graphs)
        self._candidate_force = wp.zeros(0, dtype=wp.vec3, device=dev)
        self._candidate_torque = wp.zeros(0, dtype=wp.vec3, device=dev)
        self._mesh_stream = wp.Stream(dev) if dev.is_cuda and model.mesh_count else None
        self._mesh_fork = self._mesh_join = None
        if self._mesh_stream is not None:
            self._mesh_fork, self._mesh_join = wp.Event(dev), wp.Event(dev)
        # on CUDA the bond kernel runs beside the pair kernel, on a stream of its own, when both add
        # their forces with atomics (pairs evaluated once, each bond held once): 1.02x the bonded
        # step on an H100 at 1 M particles (benchmarks/probe_bond_kernel.py)
        self._bond_stream = wp.Stream(dev) if dev.is_cuda and model.bonded else None
        self._bond_fork = self._bond_join = None
        if self._bond_stream is not None:
            self._bond_fork, self._bond_join = wp.Event(dev), wp.Event(dev)

    def describe(self) -> dict:
        """JSON-able record of how this solver steps (for run records)."""
        return {"skin_m": self.skin, "max_rayleigh_fraction": self.max_rayleigh_fraction,
                "max_critical_fraction": self.max_critical_fraction, "max_time_step_s": self.max_time_step,
                "gather_pairs": not self._pairs_once, "local_rebuild": self.local_rebuild,
                "use_graph": self.use_graph, "velocity_damping_per_s": self.velocity_damping,
                "mesh_pass_on_second_stream": self._mesh_stream is not None,
                "bond_pass_on_own_stream": self._bond_stream is not None and self._pairs_once,
                "device": str(self.model.device)}

    @property
    def skin(self) -> float:
        """The Verlet skin (m) of the contact search (see the class's Args)."""
        return self.search.skin

    @property
    def _pairs_once(self) -> bool:
        """Whether pairs are evaluated once, each by one of its particles (``not gather_pairs``):
        the contact search's pair scheme."""
        return self.search.pairs_once

    @property
    def rayleigh_time_step(self) -> float:
        """The model's Rayleigh time step (s), see :attr:`Model.rayleigh_time_step`."""
        return self.model.rayleigh_time_step

    @property
    def rebuild_count(self) -> int:
        """Contact-list rebuilds so far (reads the device counter)."""
        return self._flag(self.search.rebuilds)

    @property
    def full_rebuild_count(self) -> int:
        """Rebuilds of every particle's list so far (the first, after overflows, on request)."""
        return int(self.search.rebuilds.numpy()[1])

    @property
    def row_spill_count(self) -> int:
        """Spill chunks given to slices of rows that overflowed at a rebuild, so far."""
        return self._flag(self.search.row_spills)

    @property
    def mesh_relist_count(self) -> int:
        """Relists of the tool meshes alone so far (reads the device counter)."""
        return self._flag(self.search.mesh_relists)

    @property
    def row_layout_count(self) -> int:
        """Layouts of the contact list's rows (:meth:`warpdem.contacts.ContactList.fit_rows`) so far."""
        return self.search.layouts

    # -- checkpoints ---------------------------------------------------------------------------
    #: the contact search's device counters :meth:`to_arrays` returns
    ARRAYS = ("rebuilds", "mesh_relists", "row_spills")
    #: the scalars :meth:`to_arrays` returns, with their types
    SCALARS = (("row_layouts", int), ("checked_time_step_s", float))

    @classmethod
    def array_names(cls) -> tuple[str, ...]:
        """The names of the entries :meth:`to_arrays` gives (without copying anything)."""
        return cls.ARRAYS + tuple(name for name, _kind in cls.SCALARS)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """What of this solver a checkpoint holds: its counters of list updates (``rebuilds``
        [all, full], ``mesh_relists``, ``row_spills``, ``row_layouts``) and the last time step
        that passed :meth:`check_time_step` (``checked_time_step_s``, NaN if none), as host
        arrays. How it runs on its device (graphs, pair scheme, streams) belongs to the solver
        a checkpoint is restored into, and is not here."""
        out = host_arrays(self.search, self.ARRAYS, ())
        out["row_layouts"] = np.array(self.search.layouts, dtype=np.int64)
        out["checked_time_step_s"] = np.array(math.nan if self._dt_checked is None else self._dt_checked,
                                              dtype=np.float64)
        return out

    def load_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        """Restore what :meth:`to_arrays` gave. Raises KeyError naming a missing entry,
        ValueError naming one that does not fit."""
        load_host_arrays(self.search, arrays, self.ARRAYS, ())
        self.search.layouts = int(arrays["row_layouts"][()])
        dt = float(arrays["checked_time_step_s"][()])
        self._dt_checked = None if math.isnan(dt) else dt

    @property
    def max_time_step(self) -> float:
        """The largest dt (s) this solver takes: ``max_rayleigh_fraction`` of the Rayleigh time
        step and ``max_critical_fraction`` of the critical one, whichever is shorter."""
        return min(self.max_rayleigh_fraction * self.model.rayleigh_time_step,
                   self.max_critical_fraction * self.model.critical_time_step)

    def check_time_step(self, dt: float) -> float:
        """Return dt or raise if it exceeds the allowed fraction of the Rayleigh or the critical time step."""
        dt = check_range("dt", dt, 0.0, None, low_inclusive=False, unit="s")
        for name, step, fraction in (("Rayleigh", self.model.rayleigh_time_step, self.max_rayleigh_fraction),
                                     ("critical", self.model.critical_time_step, self.max_critical_fraction)):
            if dt > fraction * step:
                key = f"max_{name.lower()}_fraction"
                raise ConfigError(
                    f"dt = {dt:.4g} s is {dt / step:.0%} of the {name} time step {step:.4g} s; the limit is "
                    f"{fraction:.0%} ({key}), i.e. dt <= {fraction * step:.4g} s"
                )
        return dt

    # -- the contact list --------------------------------------------------------------------
    def _tick(self, phase: str, t0: float) -> float:
        if not self.profile:
            return t0
        wp.synchronize_device(self.model.device)
        t1 = _time.perf_counter()
        self.timings[phase] += t1 - t0
        return t1

    def _rebuild_launches(self, state: State) -> None:
        """Rebuild the contact list in place on the device (capturable):
        :meth:`ContactList.rebuild_launches`."""
        t0 = _time.perf_counter()
        state.contact_list.rebuild_launches(self.search, state.particle_sphere, state.mesh_transform)
        self._tick("broadphase", t0)

    def _mesh_relist_launches(self, state: State) -> None:
        """Relist the tool meshes alone in place on the device (capturable):
        :meth:`ContactList.mesh_relist_launches`."""
        t0 = _time.perf_counter()
        state.contact_list.mesh_relist_launches(self.search, state.particle_sphere, state.mesh_transform)
        self._tick("broadphase", t0)

    def rebuild_neighbor_list(self, state: State) -> None:
        """Rebuild the contact list now (growing its storage as needed), carrying every existing
        contact's history over."""
        contact_list = state.contact_list
        contact_list.match_scheme(self._pairs_once)
        self._set_mesh_pose(state)
        contact_list.need_rebuild.fill_(REBUILD_ALL)
        while True:
            self._running.fill_(1)
            self._rebuild_launches(state)
            if not contact_list.grow(state.step_count, self.search):
                break
        contact_list.lay_out(self.search)  # rows of the counts found: storage that follows the mean count

    def _set_mesh_pose(self, state: State) -> None:
        if self.model.mesh_count:
            self._clock.fill_(state.time)
            self._boundary_kinematics_launch(self._clock, state.mesh_transform, state.mesh_linear_velocity,
                                             state.mesh_angular_velocity)

    # -- bonds ---------------------------------------------------------------------------------
    def form_bonds(self, state: State, gap: float = 0.0) -> int:
        """Bond every pair of particles whose surfaces are closer than ``gap`` (m; 0 = touching
        or overlapping) and whose material pair has bond parameters (EDEM forms bonds at a
        chosen time, typically after settling). Replaces existing bonds; returns the count."""
        model = self.model
        gap = check_range("bond gap", gap, 0.0, self.skin, unit="m")
        if not model.bonded:
            raise ConfigError("form_bonds: no material pair has bond parameters "
                              "(set_interaction(a, b, Interaction(..., params={'bond_radius': ...})))")
        self.rebuild_neighbor_list(state)
        dev = model.device
        n = model.particle_count
        count = wp.zeros(n, dtype=wp.int32, device=dev)
        contact_list = state.contact_list
        slices = contact_list.slices  # the bond rows are laid out as the contacts'
        start = wp.zeros(slices + 1, dtype=wp.int32, device=dev)
        bond = wp.zeros(0, dtype=wp.int32, device=dev)
        bond_state = wp.zeros(0, dtype=bond_kernels.BondState, device=dev)
        for fill in (False, True):  # the first pass counts, for the layout; the second fills the rows
            if fill:
                start, total = lay_out_rows(count, slices, 0)
                bond = wp.zeros(total, dtype=wp.int32, device=dev)
                bond_state = wp.zeros(total, dtype=bond_kernels.BondState, device=dev)
            wp.launch(bond_kernels.form_bonds, dim=n, device=dev,
                      inputs=[self._particle_arrays(state), contact_list.arrays(), gap, start],
                      outputs=[count, bond, bond_state])
        state.bond_slice_start, state.bond_count, state.bond, state.bond_state = start, count, bond, bond_state
        state.bonds_once = contact_list.half_list
        state.bond_broken_count.zero_()
        return state.bond_total

    # -- boundaries ------------------------------------------------------------------------------
    def _boundary_kinematics_launch(self, clock: wp.array, transform: wp.array, linear_velocity: wp.array,
                                    angular_velocity: wp.array) -> None:
        wp.launch(boundary_kinematics, dim=self.model.mesh_count, device=self.model.device,
                  inputs=[clock, self.model.mesh_paths], outputs=[transform, linear_velocity, angular_velocity])

    def boundary_kinematics(self, time: float, transform: wp.array, linear_velocity: wp.array,
                            angular_velocity: wp.array) -> None:
        """Pose and velocity of every mesh at ``time`` (s), from its motion segments, into the
        given device arrays (one entry per mesh)."""
        clock = wp.array([time], dtype=wp.float64, device=self.model.device)
        self._boundary_kinematics_launch(clock, transform, linear_velocity, angular_velocity)

    # -- stepping ------------------------------------------------------------------------------
    def _physics_launches(self, state: State, dt: float) -> None:
        """Forces, integration and the clock of one step (all on the device)."""
        model = self.model
        dev = model.device
        n = model.particle_count
        t0 = _time.perf_counter()
        force, torque = state.particle_f, state.particle_torque  # views of state.particle_wrench
        contact_list = state.contact_list
        particles = self._particle_arrays(state)
        rows = contact_list.arrays()
        if self._pairs_once:
            wp.launch(zero_wrench, dim=state.particle_wrench.shape[0], device=dev,
                      inputs=[self._running], outputs=[state.particle_wrench])
        if model.mesh_count:
            self._mesh_contact_launch(state, particles, rows, dt)
        beside = bool(state.bond.shape[0]) and self._bond_stream is not None and self._pairs_once and state.bonds_once
        if beside:
            self._bond_stream.wait_stream(wp.get_stream(dev), event=self._bond_fork)
            self._bond_launch(state, particles, dt, self._bond_stream)
        wp.launch(
            self._contact_kernel, dim=n, device=dev, block_dim=CONTACT_KERNEL_BLOCK,
            inputs=[self._running, particles, rows, model.plane_point, model.plane_normal, model.plane_material, dt],
            outputs=[state.particle_wrench, self._reaction_force, self._reaction_torque],
        )
        if beside:  # before the candidates' wrenches, which are added without atomics
            wp.get_stream(dev).wait_stream(self._bond_stream, event=self._bond_join)
        if model.mesh_count:
            if self._mesh_stream is not None:
                wp.get_stream(dev).wait_stream(self._mesh_stream, event=self._mesh_join)
            wp.launch(add_candidate_wrenches, dim=contact_list.mesh_candidates.size, device=dev,
                      block_dim=SPARSE_BLOCK,
                      inputs=[self._running, contact_list.mesh_candidates, contact_list.mesh_candidate_count,
                              self._candidate_force, self._candidate_torque],
                      outputs=[force, torque])
        if model.boundary_count:
            log = (self._log.force, self._log.torque) if self._log is not None else (self._no_log, self._no_log)
            wp.launch_tiled(sum_boundary_reactions, dim=[model.boundary_count], block_dim=REACTION_BUCKETS,
                            device=dev,
                            inputs=[self._running, self._reaction_force, self._reaction_torque, self._steps],
                            outputs=[state.boundary_force, state.boundary_torque, *log])
        if state.bond.shape[0] and not beside:
            self._bond_launch(state, particles, dt, None)
        t0 = self._tick("contact", t0)
        limit_sq = (0.5 * self.skin) ** 2
        request = REBUILD_MOVERS if self.local_rebuild else REBUILD_ALL
        damping = math.exp(-self.velocity_damping * dt)  # 1.0 exactly without damping
        wp.launch(
            integrate_particles, dim=n, device=dev,
            inputs=[self._running, model.particle_body, model.particle_properties, model.gravity, dt,
                    force, torque, contact_list.reference_q, limit_sq, request, damping],
            outputs=[state.particle_sphere, state.particle_qd, state.particle_omega, contact_list.need_rebuild,
                     self._first_bad],
        )
        if model.body_count:
            wp.launch(body_kernels.accumulate_body_wrench, dim=model.body_count, device=dev,
                      inputs=[self._running, model.body_first, model.body_components, state.body_q, state.particle_q,
                              force, torque],
                      outputs=[state.body_f, state.body_torque])
            wp.launch(body_kernels.integrate_bodies, dim=model.body_count, device=dev,
                      inputs=[self._running, model.body_inv_mass, model.body_inv_inertia, model.gravity, dt,
                              damping, state.body_f, state.body_torque],
                      outputs=[state.body_q, state.body_rot, state.body_qd, state.body_angular_momentum,
                               state.body_omega])
            wp.launch(body_kernels.place_components, dim=n, device=dev,
                      inputs=[self._running, model.particle_body, model.particle_offset, state.body_q, state.body_rot,
                              state.body_qd, state.body_omega, contact_list.reference_q, limit_sq, request],
                      outputs=[state.particle_q, state.particle_qd, state.particle_omega, contact_list.need_rebuild,
                               self._first_bad])
        wp.launch(advance_clock, dim=1, device=dev,
                  inputs=[wp.float64(dt), self._clock, self._steps, self._first_bad, n], outputs=[self._running])
        self._tick("integration", t0)

    def _particle_arrays(self, state: State) -> ParticleArrays:
        """The particles of ``state`` as the force kernels take them."""
        model = self.model
        return particle_arrays(model.particle_properties, model.pair_params, model.num_materials,
                               state.particle_sphere, state.particle_qd, state.particle_omega)

    def _bond_launch(self, state: State, particles: ParticleArrays, dt: float, stream: wp.Stream | None) -> None:
        """The bonds' forces (on ``stream``, or the device's current one)."""
        model = self.model
        wp.launch(
            bond_kernels.compute_bond_forces, dim=model.particle_count, device=model.device,
            block_dim=bond_kernels.BOND_KERNEL_BLOCK, stream=stream,
            inputs=[self._running, particles, state.bond_slice_start, state.bond_count, state.bond,
                    state.bond_state, int(state.bonds_once), dt],
            outputs=[state.particle_wrench, state.bond_broken_count],
        )

    def _mesh_contact_launch(self, state: State, particles: ParticleArrays, rows: ContactListArrays,
                             dt: float) -> None:
        """The tool meshes' forces on their candidates; on CUDA on the mesh stream, forked from
        the main one, so that the pair kernel runs meanwhile (joined in :meth:`_physics_launches`)."""
        model = self.model
        dev = model.device
        stream = self._mesh_stream
        contact_list = state.contact_list
        if stream is not None:
            stream.wait_stream(wp.get_stream(dev), event=self._mesh_fork)
        wp.launch(
            self._mesh_contact_kernel, dim=contact_list.mesh_candidates.size, device=dev, block_dim=SPARSE_BLOCK,
            stream=stream,
            inputs=[self._running, contact_list.mesh_candidates, contact_list.mesh_candidate_count, particles, rows,
                    model.plane_count, model.mesh_id, model.mesh_material,
                    model.max_tension_range, state.mesh_transform, state.mesh_linear_velocity,
                    state.mesh_angular_velocity, dt],
            outputs=[self._candidate_force, self._candidate_torque, self._reaction_force, self._reaction_torque],
        )

    def _size_candidate_buffers(self, state: State) -> None:
        """Match the mesh pass's buffers to the contact list's ``mesh_candidates`` (before any
        launch or capture: graphs capture the buffers' addresses)."""
        size = state.contact_list.mesh_candidates.size
        if self._candidate_force.size != size:
            dev = self.model.device
            self._candidate_force = wp.zeros(size, dtype=wp.vec3, device=dev)
            self._candidate_torque = wp.zeros(size, dtype=wp.vec3, device=dev)

    def _step_launches(self, state: State, dt: float) -> None:
        """One step: tool poses, the rebuild or mesh relist if wanted (conditional nodes), then the
        physics, whose kernels return at once when the run has stopped -- so that a captured
        sequence of steps stops where the host must act."""
        model = self.model
        dev = model.device
        contact_list = state.contact_list
        if model.mesh_count:
            wp.launch(move_tools, dim=model.mesh_count, device=dev,
                      inputs=[self._clock, model.mesh_paths, contact_list.mesh_reference_transform,
                              model.mesh_radius, 0.5 * self.skin],
                      outputs=[state.mesh_transform, state.mesh_linear_velocity, state.mesh_angular_velocity,
                               contact_list.need_mesh_relist])
        wp.launch(list_updates_wanted, dim=1, device=dev,
                  inputs=[contact_list.need_rebuild, contact_list.need_mesh_relist, self._running],
                  outputs=[self._do_rebuild, self._do_mesh_relist])
        wp.capture_if(self._do_rebuild, on_true=lambda: self._rebuild_launches(state))
        if model.mesh_count:
            wp.capture_if(self._do_mesh_relist, on_true=lambda: self._mesh_relist_launches(state))
        # the physics unconditionally: its kernels return at once when the run has stopped. A
        # conditional node costs ~10 us on an H100 when its body runs and ~5 us when skipped, so
        # that without one around the physics the 100 k bin's step runs 1.06-1.08x faster and the
        # 1 M one 1.02x (benchmarks/probe_fixed_costs.py)
        self._physics_launches(state, dt)

    def _graph(self, state: State, dt: float, steps: int) -> wp.Graph:
        """The captured graph of ``steps`` steps for this state's current arrays."""
        cl = state.contact_list
        arrays = (state.particle_sphere, *(getattr(cl, name) for name in cl.ARRAYS + cl.WORK_ARRAYS),
                  state.bond_slice_start, state.bond_count, state.bond, state.bond_state, state.boundary_force,
                  state.mesh_transform, self._candidate_force)
        # sizes too: a graph holds them (a launch's dim, the spill chunks' bound), and an array
        # allocated anew, of another size, can get the address of one freed before
        key = (steps, dt, id(self._log), tuple((a.ptr, a.shape) for a in arrays), state.bonds_once)
        graph = self._graphs.get(key)
        if graph is None:
            if len(self._graphs) > 8:
                self._graphs.clear()
            with wp.ScopedCapture(device=self.model.device) as capture:
                for _ in range(steps):
                    self._step_launches(state, dt)
            graph = self._graphs[key] = capture.graph
        return graph

    def advance(self, state: State, dt: float, steps: int, log: BoundaryLog | None = None) -> None:
        """Advance ``state`` by ``steps`` steps of ``dt`` (s) in place; the same as calling
        :meth:`step` ``steps`` times. With ``log``, the force and torque on every boundary at
        each of these steps are written to it (``steps <= log.capacity``).

        Raises :class:`SimulationError` (the state stays at the failed step) when a position,
        velocity or angular velocity stops being finite."""
        if dt != self._dt_checked:
            self.check_time_step(dt)
            self._dt_checked = dt
        steps = int(check_range("steps", steps, 0, None))
        if log is not None and steps > log.capacity:
            raise ConfigError(f"steps = {steps}: more than the boundary log holds ({log.capacity})")
        if steps == 0:
            return
        model = self.model
        n = model.particle_count
        self._log = log
        state.contact_list.match_scheme(self._pairs_once)
        if self._flag(state.contact_list.need_rebuild) >= REBUILD_ALL:  # a first list: rows then fitted to its counts
            self.rebuild_neighbor_list(state)
        self._size_candidate_buffers(state)
        self._clock.fill_(state.time)
        self._steps.zero_()
        self._running.fill_(1)
        graphs = self.use_graph and not self.profile
        failed = None
        try:
            done = 0
            while done < steps:
                if graphs:  # the arrays stay where they are within a pass: each graph looked up once
                    left = steps - done
                    for size, replays in ((self.GRAPH_STEPS, left // self.GRAPH_STEPS), (1, left % self.GRAPH_STEPS)):
                        if replays:
                            graph = self._graph(state, dt, size)
                            for _ in range(replays):
                                wp.capture_launch(graph)
                else:
                    for _ in range(steps - done):
                        self._step_launches(state, dt)
                        if self._flag(self._running) == 0:
                            break
                done = self._flag(self._steps)
                if self._flag(self._running) == 0:
                    bad = self._flag(self._first_bad)
                    if bad < n:
                        failed = bad
                        break
                    # the list outgrew its storage at a rebuild: grow it and go on (the rebuild is redone)
                    state.contact_list.grow(state.step_count + done, self.search)
                    self._size_candidate_buffers(state)
                    self._running.fill_(1)
        finally:  # the host's clock follows the device's, whatever stopped the loop
            self._log = None
            state.time = float(self._clock.numpy()[0])
            state.step_count += self._flag(self._steps)
        if failed is not None:
            raise SimulationError(
                f"step {state.step_count} (t = {state.time:.6g} s): particle {failed} has a non-finite "
                f"position, velocity or angular velocity; the time step {dt:g} s is probably too large "
                f"for the contact stiffness or speed"
            )

    def _flag(self, a: wp.array) -> int:
        return int(a.numpy()[0])

    def step(self, state: State, dt: float) -> None:
        """Advance ``state`` by ``dt`` (s) in place."""
        self.advance(state, dt, 1)

    def reaction_log(self, log: BoundaryLog, steps: int) -> tuple[np.ndarray, np.ndarray]:
        """The first ``steps`` rows of ``log`` on the host: force (steps, boundaries, 3) in N and
        torque in N m."""
        return (np.array(log.force.numpy()[:steps], copy=True), np.array(log.torque.numpy()[:steps], copy=True))

