"""Solver: advances a :class:`State` of a :class:`Model` by one time step."""
from __future__ import annotations

import math
import time as _time

import warp as wp

from .errors import ConfigError, SimulationError, check_range
from .kernels import bodies as body_kernels
from .kernels import bonds as bond_kernels
from .kernels.broadphase import build_neighbor_list
from .kernels.contact import compute_contact_forces
from .kernels.contact_laws import ContactHistory
from .kernels.integration import boundary_kinematics, integrate_particles, step_monitor
from .model import Model, State


class Solver:
    """Explicit DEM solver: neighbour list, contact forces, symplectic Euler.

    Args:
        model: the finalized model.
        skin: Verlet skin (m): pairs closer than R_i + R_j + skin are listed; the list is rebuilt
            once any particle has moved skin/2 since the last build, so no contact is missed.
            Default 0.5 x the smallest radius.
        max_rayleigh_fraction: the largest allowed dt as a fraction of the Rayleigh time step
            (EDEM recommends 0.2-0.4). Default 0.4.
        profile: synchronise after each phase and accumulate wall time per phase in ``timings``
            (s) -- for benchmarks only, it slows CUDA runs.
    """

    PHASES = ("broadphase", "contact", "integration", "monitor")

    def __init__(
        self,
        model: Model,
        skin: float | None = None,
        max_rayleigh_fraction: float = 0.4,
        profile: bool = False,
    ) -> None:
        self.model = model
        # a cohesive contact stays listed while in tension only if the skin covers its reach
        reach = model.max_tension_range
        if skin is None:
            self.skin = max(0.5 * model.min_radius, 1.5 * reach)
        else:
            self.skin = check_range("skin", skin, reach, None, False, unit="m")
        self.max_rayleigh_fraction = check_range("max_rayleigh_fraction", max_rayleigh_fraction, 0.0, 1.0, False)
        self.profile = profile
        self.timings = {k: 0.0 for k in self.PHASES}
        self.rebuild_count = 0
        self._dt_checked: float | None = None  # the last dt that passed check_time_step
        dev = model.device
        self.grid_cell = 2.0 * model.max_radius + self.skin
        dim = int(min(128, max(8, math.ceil((2.0 * model.particle_count) ** (1.0 / 3.0)))))
        self.grid = wp.HashGrid(dim, dim, dim, device=dev)
        self._max_disp_sq = wp.zeros(1, dtype=float, device=dev)
        self._first_bad = wp.zeros(1, dtype=wp.int32, device=dev)

    @property
    def rayleigh_time_step(self) -> float:
        return self.model.rayleigh_time_step

    def check_time_step(self, dt: float) -> float:
        """Return dt or raise if it exceeds the allowed fraction of the Rayleigh time step."""
        dt = check_range("dt", dt, 0.0, None, low_inclusive=False, unit="s")
        limit = self.max_rayleigh_fraction * self.model.rayleigh_time_step
        if dt > limit:
            raise ConfigError(
                f"dt = {dt:.4g} s is {dt / self.model.rayleigh_time_step:.0%} of the Rayleigh time step "
                f"{self.model.rayleigh_time_step:.4g} s; the limit is {self.max_rayleigh_fraction:.0%} "
                f"(max_rayleigh_fraction), i.e. dt <= {limit:.4g} s"
            )
        return dt

    # -- phases ------------------------------------------------------------------------------
    def _tick(self, phase: str, t0: float) -> float:
        if not self.profile:
            return t0
        wp.synchronize_device(self.model.device)
        t1 = _time.perf_counter()
        self.timings[phase] += t1 - t0
        return t1

    def rebuild_neighbor_list(self, state: State) -> None:
        """Build the neighbour list now, carrying every pair's history over."""
        model = self.model
        dev = model.device
        n = model.particle_count
        self.grid.build(state.particle_q, self.grid_cell)
        k_old = state.max_neighbors
        k_new = k_old
        while True:
            count = wp.empty(n, dtype=wp.int32, device=dev)
            neighbor = wp.empty(n * k_new, dtype=wp.int32, device=dev)
            history = wp.empty(n * k_new, dtype=ContactHistory, device=dev)
            wp.launch(
                build_neighbor_list, dim=n, device=dev,
                inputs=[self.grid.id, state.particle_q, model.particle_radius, model.particle_body, self.grid_cell,
                        self.skin, k_new,
                        state.neighbor_count, state.neighbor, state.contact_history, k_old],
                outputs=[count, neighbor, history],
            )
            most = int(count.numpy().max())
            if most <= k_new:
                break
            k_new = 8 * math.ceil(most * 1.25 / 8)  # overflow: enlarge the slots and build again
        state.max_neighbors = k_new
        state.neighbor_count, state.neighbor, state.contact_history = count, neighbor, history
        wp.copy(state.reference_q, state.particle_q)
        state.neighbor_list_valid = True
        self.rebuild_count += 1

    def form_bonds(self, state: State, gap: float = 0.0) -> int:
        """Bond every pair of particles whose surfaces are closer than ``gap`` (m; 0 = touching
        or overlapping) and whose material pair has bond parameters (EDEM forms bonds at a
        chosen time, typically after settling). Replaces existing bonds; returns the count."""
        model = self.model
        gap = check_range("bond gap", gap, 0.0, self.skin, unit="m")
        if not any(it.bonded for it in model.interactions.values()):
            raise ConfigError("form_bonds: no material pair has bond parameters (set_interaction(..., bond_radius=...))")
        if not state.neighbor_list_valid:
            self.rebuild_neighbor_list(state)
        n = model.particle_count
        k = max(state.max_neighbors, 1)
        while True:
            count = wp.zeros(n, dtype=wp.int32, device=model.device)
            partner = wp.zeros(n * k, dtype=wp.int32, device=model.device)
            bonds = wp.zeros(n * k, dtype=bond_kernels.BondState, device=model.device)
            wp.launch(bond_kernels.form_bonds, dim=n, device=model.device,
                      inputs=[state.particle_q, model.particle_radius, model.particle_material, model.pair_params,
                              model.num_materials, state.max_neighbors, state.neighbor_count, state.neighbor, gap, k],
                      outputs=[count, partner, bonds])
            most = int(count.numpy().max())
            if most <= k:
                break
            k = most
        state.max_bonds, state.bond_count, state.bond_partner, state.bond_state = k, count, partner, bonds
        state.bond_broken_count.zero_()
        return state.bond_total

    def _integrate_bodies(self, state: State, dt: float) -> None:
        model = self.model
        dev = model.device
        wp.launch(body_kernels.accumulate_body_wrench, dim=model.body_count, device=dev,
                  inputs=[model.body_first, model.body_components, state.body_q, state.particle_q,
                          state.particle_f, state.particle_torque],
                  outputs=[state.body_f, state.body_torque])
        wp.launch(body_kernels.integrate_bodies, dim=model.body_count, device=dev,
                  inputs=[model.body_inv_mass, model.body_inv_inertia, model.gravity, dt, state.body_f,
                          state.body_torque],
                  outputs=[state.body_q, state.body_rot, state.body_qd, state.body_angular_momentum, state.body_omega])
        wp.launch(body_kernels.place_components, dim=model.particle_count, device=dev,
                  inputs=[model.particle_body, model.particle_offset, state.body_q, state.body_rot, state.body_qd,
                          state.body_omega],
                  outputs=[state.particle_q, state.particle_qd, state.particle_omega])

    def boundary_kinematics(self, time: float, transform: wp.array, linear_velocity: wp.array,
                            angular_velocity: wp.array) -> None:
        """Pose and velocity of every mesh at ``time`` (s), from its motion segments, into the
        given device arrays (one entry per mesh)."""
        model = self.model
        wp.launch(
            boundary_kinematics, dim=model.mesh_count, device=model.device,
            inputs=[wp.float64(time), model.mesh_initial_position, model.mesh_initial_rotation,
                    model.mesh_segment_offset, model.mesh_segment_count, model.mesh_segment_start,
                    model.mesh_segment_linear_velocity, model.mesh_segment_angular_velocity],
            outputs=[transform, linear_velocity, angular_velocity],
        )

    def step(self, state: State, dt: float) -> None:
        """Advance ``state`` by ``dt`` (s) in place."""
        model = self.model
        dev = model.device
        n = model.particle_count
        if dt != self._dt_checked:
            self.check_time_step(dt)
            self._dt_checked = dt
        t0 = _time.perf_counter()
        if not state.neighbor_list_valid:
            self.rebuild_neighbor_list(state)
        t0 = self._tick("broadphase", t0)

        if model.mesh_count:
            self.boundary_kinematics(state.time, state.mesh_transform, state.mesh_linear_velocity,
                                     state.mesh_angular_velocity)
        state.boundary_force.zero_()
        state.boundary_torque.zero_()
        wp.launch(
            compute_contact_forces, dim=n, device=dev,
            inputs=[model.particle_radius, model.particle_inv_mass, model.particle_inv_inertia,
                    model.particle_material, model.pair_params, model.num_materials,
                    state.particle_q, state.particle_qd, state.particle_omega,
                    state.max_neighbors, state.neighbor_count, state.neighbor, state.contact_history,
                    model.plane_point, model.plane_normal, model.plane_material,
                    model.mesh_id, model.mesh_material, model.mesh_lower, model.mesh_upper, model.max_tension_range,
                    state.mesh_transform,
                    state.mesh_linear_velocity, state.mesh_angular_velocity,
                    state.wall_slots, state.wall_id, state.wall_history, dt],
            outputs=[state.particle_f, state.particle_torque, state.boundary_force, state.boundary_torque],
        )
        if state.max_bonds:
            wp.launch(
                bond_kernels.compute_bond_forces, dim=n, device=dev,
                inputs=[state.particle_q, state.particle_qd, state.particle_omega, model.particle_radius,
                        model.particle_material, model.pair_params, model.num_materials, state.max_bonds,
                        state.bond_count, state.bond_partner, state.bond_state, dt],
                outputs=[state.particle_f, state.particle_torque, state.bond_broken_count],
            )
        t0 = self._tick("contact", t0)

        wp.launch(
            integrate_particles, dim=n, device=dev,
            inputs=[model.particle_body, model.particle_inv_mass, model.particle_inv_inertia, model.gravity, dt,
                    state.particle_f, state.particle_torque],
            outputs=[state.particle_q, state.particle_qd, state.particle_omega],
        )
        if model.body_count:
            self._integrate_bodies(state, dt)
        state.time += dt
        state.step_count += 1
        t0 = self._tick("integration", t0)

        self._max_disp_sq.zero_()
        self._first_bad.fill_(n)
        wp.launch(
            step_monitor, dim=n, device=dev,
            inputs=[state.particle_q, state.particle_qd, state.particle_omega, state.reference_q],
            outputs=[self._max_disp_sq, self._first_bad],
        )
        bad = int(self._first_bad.numpy()[0])
        if bad < n:
            raise SimulationError(
                f"step {state.step_count} (t = {state.time:.6g} s): particle {bad} has a non-finite position, "
                f"velocity or angular velocity; the time step {dt:g} s is probably too large for the contact "
                f"stiffness or speed"
            )
        if float(self._max_disp_sq.numpy()[0]) > (0.5 * self.skin) ** 2:
            state.neighbor_list_valid = False
        self._tick("monitor", t0)
