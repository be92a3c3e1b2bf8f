"""Reference yardstick 2: the straightforward Hertz-Mindlin step the performance issue quotes (not engine code).

What it is
----------
The performance issue's second peer figure (4.0e9 particle-steps/s at 1 M and 4 M particles on
an H100, 2.9e9 at 100 k with a CUDA graph, about 630 B/particle) is "a straightforward
Hertz-Mindlin step with tangential history in Warp: fixed contact slots per particle, a Verlet
skin with the list rebuilt every 10 steps, particles sorted by grid cell", and warpdem's target
is 1.5x that. This module is that step, written here so that it runs on the same bed, device and
dt as warpdem in the same process:

1. every ``rebuild_every`` steps (a fixed count: it can miss a contact where a particle moves
   half the skin in fewer steps -- warpdem rebuilds on displacement instead): ``wp.HashGrid``
   over the positions, every particle array and contact row moved into the grid's cell order
   (partners renumbered), and each particle's ``SLOTS`` fixed slots filled from the same grid
   with the partners closer than R_i + R_j + skin, each keeping the tangential spring it had in
   the old list;
2. one thread per particle gathers its whole row (every pair evaluated by both particles, no
   atomics): Hertz-Mindlin as EDEM defines it -- F_n = 4/3 E* sqrt(R*) d^1.5 - 2 sqrt(5/6) beta
   sqrt(S_n m*) v_n, F_t = -S_t xi - 2 sqrt(5/6) beta sqrt(S_t m*) v_t, |F_t| <= mu_s F_n, the
   spring xi turned onto the new tangent plane each step and reset to the Coulomb limit when
   sliding -- plus Hertz with damping, frictionless, against the floor and the four side walls;
3. symplectic Euler: v += a dt, w += alpha dt, x += v dt.

No rolling resistance, no tool, no cohesion, no monitor. Its particle-particle physics is
warpdem's Hertz-Mindlin law with the rolling friction at zero, written again independently (the
test compares the two on a free cluster).

    python benchmarks/reference_hertz_mindlin.py --device cpu --particles 5000 --steps 200
"""
from __future__ import annotations

import math

import numpy as np
import warp as wp
from reference_kernels import grid_dims, lattice_command, speed, time_steps

SLOTS = 16  # contact slots per particle, fixed (unless a row needs more: see run_reference_hertz_mindlin)
REBUILD_EVERY = 10  # steps between list rebuilds, fixed
DAMPING_PREFACTOR = 2.0 * math.sqrt(5.0 / 6.0)  # EDEM's


@wp.kernel
def cell_order(grid: wp.uint64, order: wp.array(dtype=wp.int32), rank: wp.array(dtype=wp.int32)):
    """order[t]: the particle at place t of the grid's cell order; rank: its inverse."""
    t = wp.tid()
    i = wp.hash_grid_point_id(grid, t)
    order[t] = i
    rank[i] = t


@wp.kernel
def sort_particles(
    order: wp.array(dtype=wp.int32),
    rank: wp.array(dtype=wp.int32),
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    w: wp.array(dtype=wp.vec3),
    props: wp.array(dtype=wp.vec3),
    ids: wp.array(dtype=wp.int32),
    count: wp.array(dtype=wp.int32),
    partner: wp.array(dtype=wp.int32),
    spring: wp.array(dtype=wp.vec3),
    x_out: wp.array(dtype=wp.vec3),
    v_out: wp.array(dtype=wp.vec3),
    w_out: wp.array(dtype=wp.vec3),
    props_out: wp.array(dtype=wp.vec3),
    ids_out: wp.array(dtype=wp.int32),
    count_out: wp.array(dtype=wp.int32),
    partner_out: wp.array(dtype=wp.int32),
    spring_out: wp.array(dtype=wp.vec3),
    slots: int,
):
    """Particle ``order[t]`` and its contact row to place t, its partners renumbered by ``rank``."""
    t = wp.tid()
    i = order[t]
    x_out[t] = x[i]
    v_out[t] = v[i]
    w_out[t] = w[i]
    props_out[t] = props[i]
    ids_out[t] = ids[i]
    c = count[i]
    count_out[t] = c
    for k in range(c):
        partner_out[t * slots + k] = rank[partner[i * slots + k]]
        spring_out[t * slots + k] = spring[i * slots + k]


@wp.kernel
def build_list(
    grid: wp.uint64,
    rank: wp.array(dtype=wp.int32),
    x: wp.array(dtype=wp.vec3),
    props: wp.array(dtype=wp.vec3),
    skin: float,
    query_radius: float,
    old_count: wp.array(dtype=wp.int32),
    old_partner: wp.array(dtype=wp.int32),
    old_spring: wp.array(dtype=wp.vec3),
    count: wp.array(dtype=wp.int32),
    partner: wp.array(dtype=wp.int32),
    spring: wp.array(dtype=wp.vec3),
    slots: int,
    overflow: wp.array(dtype=wp.int32),
):
    """Particle i's partners closer than R_i + R_j + skin (m) into its ``slots`` fixed slots
    (``grid`` holds the particles before their sort, ``rank`` their places after it),
    each with the tangential spring (m) its pair had in the old row; partners beyond the slots
    are dropped, counted in ``overflow[0]``, and the longest row wanted is ``overflow[1]``."""
    i = wp.tid()
    x_i = x[i]
    r_i = props[i][0]
    old = old_count[i]
    c = wp.int32(0)
    query = wp.hash_grid_query(grid, x_i, query_radius)
    point = wp.int32(0)
    while wp.hash_grid_query_next(query, point):
        j = rank[point]
        if j != i:
            if wp.length(x_i - x[j]) < r_i + props[j][0] + skin:
                if c < slots:
                    xi = wp.vec3(0.0)
                    for k in range(old):
                        if old_partner[i * slots + k] == j:
                            xi = old_spring[i * slots + k]
                    partner[i * slots + c] = j
                    spring[i * slots + c] = xi
                else:
                    wp.atomic_add(overflow, 0, 1)
                c = c + 1
    if c > slots:
        wp.atomic_max(overflow, 1, c)
    count[i] = wp.min(c, slots)


@wp.func
def wall_force(overlap: float, normal: wp.vec3, v: wp.vec3, r: float, m: float, e_eff: float, beta: float) -> wp.vec3:
    """Hertz normal force with EDEM damping (N) of a frictionless wall on a sphere."""
    if overlap <= 0.0:
        return wp.vec3(0.0)
    kn = 2.0 * e_eff * wp.sqrt(r * overlap)
    vn = wp.dot(v, normal)
    return wp.max(kn * overlap * (2.0 / 3.0) - DAMPING_PREFACTOR * beta * wp.sqrt(kn * m) * vn, 0.0) * normal


@wp.kernel
def hertz_mindlin_forces(
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    w: wp.array(dtype=wp.vec3),
    props: wp.array(dtype=wp.vec3),
    count: wp.array(dtype=wp.int32),
    partner: wp.array(dtype=wp.int32),
    spring: wp.array(dtype=wp.vec3),
    slots: int,
    youngs_modulus_eff: float,
    shear_modulus_eff: float,
    damping_ratio: float,
    static_friction: float,
    box_lower: wp.vec3,
    box_upper: wp.vec3,
    dt: float,
    force: wp.array(dtype=wp.vec3),
    torque: wp.array(dtype=wp.vec3),
):
    """Force (N) and torque (N m) on particle i from its row and the box; the row's springs
    advanced. ``props``: radius (m), inverse mass (1/kg), inverse moment of inertia (1/(kg m^2)))."""
    i = wp.tid()
    x_i = x[i]
    v_i = v[i]
    w_i = w[i]
    p_i = props[i]
    r_i = p_i[0]
    f = wp.vec3(0.0)
    t = wp.vec3(0.0)
    for k in range(count[i]):
        s = i * slots + k
        j = partner[s]
        d = x_i - x[j]
        dist = wp.length(d)
        p_j = props[j]
        r_j = p_j[0]
        overlap = r_i + r_j - dist
        if overlap > 0.0 and dist > 0.0:
            n = d / dist
            lever_i = -(r_i - 0.5 * overlap) * n
            lever_j = (r_j - 0.5 * overlap) * n
            v_rel = (v_i + wp.cross(w_i, lever_i)) - (v[j] + wp.cross(w[j], lever_j))
            r_eff = r_i * r_j / (r_i + r_j)
            m_eff = 1.0 / (p_i[1] + p_j[1])
            a = wp.sqrt(r_eff * overlap)
            kn = 2.0 * youngs_modulus_eff * a
            vn = wp.dot(v_rel, n)
            fn = wp.max(kn * overlap * (2.0 / 3.0) - DAMPING_PREFACTOR * damping_ratio * wp.sqrt(kn * m_eff) * vn, 0.0)
            kt = 8.0 * shear_modulus_eff * a
            v_t = v_rel - vn * n
            # the old spring turned onto the new tangent plane, its length kept
            xi = spring[s]
            xi_len = wp.length(xi)
            xi = xi - wp.dot(xi, n) * n
            xi_t = wp.length(xi)
            if xi_t > 0.0:
                xi = xi * (xi_len / xi_t)
            xi = xi + v_t * dt
            ft = -kt * xi - (DAMPING_PREFACTOR * damping_ratio * wp.sqrt(kt * m_eff)) * v_t
            limit = static_friction * fn
            ft_len = wp.length(ft)
            if ft_len > limit:
                ft = ft * (limit / ft_len)
                xi = -ft / kt
            spring[s] = xi
            fc = fn * n + ft
            f = f + fc
            t = t + wp.cross(lever_i, fc)
        else:
            spring[s] = wp.vec3(0.0)
    m_i = 1.0 / p_i[1]
    e_wall = youngs_modulus_eff
    f = f + wall_force(r_i - (x_i[2] - box_lower[2]), wp.vec3(0.0, 0.0, 1.0), v_i, r_i, m_i, e_wall, damping_ratio)
    f = f + wall_force(r_i - (x_i[0] - box_lower[0]), wp.vec3(1.0, 0.0, 0.0), v_i, r_i, m_i, e_wall, damping_ratio)
    f = f + wall_force(r_i - (box_upper[0] - x_i[0]), wp.vec3(-1.0, 0.0, 0.0), v_i, r_i, m_i, e_wall, damping_ratio)
    f = f + wall_force(r_i - (x_i[1] - box_lower[1]), wp.vec3(0.0, 1.0, 0.0), v_i, r_i, m_i, e_wall, damping_ratio)
    f = f + wall_force(r_i - (box_upper[1] - x_i[1]), wp.vec3(0.0, -1.0, 0.0), v_i, r_i, m_i, e_wall, damping_ratio)
    force[i] = f
    torque[i] = t


@wp.kernel
def integrate(
    force: wp.array(dtype=wp.vec3),
    torque: wp.array(dtype=wp.vec3),
    props: wp.array(dtype=wp.vec3),
    gravity: wp.vec3,
    dt: float,
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    w: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    p = props[i]
    v_i = v[i] + (force[i] * p[1] + gravity) * dt
    v[i] = v_i
    w[i] = w[i] + torque[i] * (p[2] * dt)
    x[i] = x[i] + v_i * dt


class HertzMindlinReference:
    """The straightforward step's arrays on ``device`` and its step, ``step()``.

    Particles (m, m/s, rad/s) start in the order given; ``state()`` returns them in that order.
    Material: one soil, E* and G* of the soil-soil pair from the shear modulus G (Pa) and
    Poisson's ratio nu (E* = G (1 + nu) / (1 - nu^2), G* = G / (2 (2 - nu))), the damping ratio
    beta >= 0 of the damping terms (the engine solves it from the restitution), the static
    friction coefficient and the density (kg/m^3)."""

    def __init__(self, positions: np.ndarray, radii: np.ndarray, device: str, dt: float, skin: float, *,
                 shear_modulus: float, poisson_ratio: float, damping_ratio: float, static_friction: float,
                 density: float, gravity: tuple[float, float, float] = (0.0, 0.0, -9.81),
                 box_lower: tuple[float, float, float] = (-1e6, -1e6, -1e6),
                 box_upper: tuple[float, float, float] = (1e6, 1e6, 1e6),
                 velocities: np.ndarray | None = None, angular_velocities: np.ndarray | None = None,
                 rebuild_every: int = REBUILD_EVERY, slots: int = SLOTS):
        q = np.ascontiguousarray(np.asarray(positions, dtype=np.float32).reshape(-1, 3))
        n = self.n = len(q)
        r = np.broadcast_to(np.asarray(radii, dtype=np.float64), (n,))
        mass = 4.0 / 3.0 * math.pi * r**3 * density
        props = np.column_stack([r, 1.0 / mass, 1.0 / (0.4 * mass * r**2)]).astype(np.float32)
        self.device = dev = wp.get_device(device)
        self.dt, self.skin, self.rebuild_every, self.slots = float(dt), float(skin), int(rebuild_every), int(slots)
        self.youngs_modulus_eff = shear_modulus * (1.0 + poisson_ratio) / (1.0 - poisson_ratio**2)
        self.shear_modulus_eff = shear_modulus / (2.0 * (2.0 - poisson_ratio))
        self.damping_ratio = float(damping_ratio)
        self.static_friction = float(static_friction)
        self.gravity, self.box_lower, self.box_upper = wp.vec3(*gravity), wp.vec3(*box_lower), wp.vec3(*box_upper)
        zero = np.zeros((n, 3), np.float32)

        def particle_arrays(vel, omega) -> dict:
            return {
                "x": wp.array(q, dtype=wp.vec3, device=dev),
                "v": wp.array(zero if vel is None else np.asarray(vel, np.float32), dtype=wp.vec3, device=dev),
                "w": wp.array(zero if omega is None else np.asarray(omega, np.float32), dtype=wp.vec3, device=dev),
                "props": wp.array(props, dtype=wp.vec3, device=dev),
                "ids": wp.array(np.arange(n, dtype=np.int32), dtype=wp.int32, device=dev),
                "count": wp.zeros(n, dtype=wp.int32, device=dev),
                "partner": wp.zeros(n * self.slots, dtype=wp.int32, device=dev),
                "spring": wp.zeros(n * self.slots, dtype=wp.vec3, device=dev),
            }

        # the particles and their rows, and a second set the rebuild sorts into
        self.now = particle_arrays(velocities, angular_velocities)
        self.sorted = particle_arrays(None, None)
        self.force = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.torque = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.order = wp.zeros(n, dtype=wp.int32, device=dev)
        self.rank = wp.zeros(n, dtype=wp.int32, device=dev)
        self.overflow = wp.zeros(2, dtype=wp.int32, device=dev)  # partners dropped, the longest row wanted
        self.query_radius = 2.0 * float(r.max()) + self.skin
        self.grid = wp.HashGrid(*grid_dims(q, self.query_radius, n), device=dev)
        self.steps_done = 0

    def rebuild(self) -> None:
        """Sort the particles and their rows by grid cell, then fill the rows anew."""
        a, b, dev, n = self.now, self.sorted, self.device, self.n
        self.grid.build(a["x"], self.query_radius)
        wp.launch(cell_order, dim=n, device=dev, inputs=[self.grid.id], outputs=[self.order, self.rank])
        keys = ("x", "v", "w", "props", "ids", "count", "partner", "spring")
        wp.launch(sort_particles, dim=n, device=dev, inputs=[self.order, self.rank, *(a[k] for k in keys)],
                  outputs=[*(b[k] for k in keys), self.slots])
        for k in ("x", "v", "w", "props", "ids"):
            wp.copy(a[k], b[k])
        wp.launch(build_list, dim=n, device=dev,
                  inputs=[self.grid.id, self.rank, a["x"], a["props"], self.skin, self.query_radius,
                          b["count"], b["partner"], b["spring"]],
                  outputs=[a["count"], a["partner"], a["spring"], self.slots, self.overflow])

    def step(self) -> None:
        if self.steps_done % self.rebuild_every == 0:
            self.rebuild()
        self.move()
        self.steps_done += 1

    def move(self) -> None:
        """The contact forces and one step of integration, on the current list."""
        a, dev, n = self.now, self.device, self.n
        wp.launch(hertz_mindlin_forces, dim=n, device=dev,
                  inputs=[a["x"], a["v"], a["w"], a["props"], a["count"], a["partner"], a["spring"], self.slots,
                          self.youngs_modulus_eff, self.shear_modulus_eff, self.damping_ratio, self.static_friction,
                          self.box_lower, self.box_upper, self.dt],
                  outputs=[self.force, self.torque])
        wp.launch(integrate, dim=n, device=dev, inputs=[self.force, self.torque, a["props"], self.gravity, self.dt],
                  outputs=[a["x"], a["v"], a["w"]])

    def state(self) -> dict:
        """Positions (m), velocities (m/s), angular velocities (rad/s) in the order given."""
        ids = self.now["ids"].numpy()
        out = {}
        for k in ("x", "v", "w"):
            values = self.now[k].numpy()
            out[k] = np.empty_like(values)
            out[k][ids] = values
        return out

    def device_bytes(self) -> int:
        """Bytes of the step's own arrays (the hash grid's internal buffers not included)."""
        arrays = [*self.now.values(), *self.sorted.values(), self.force, self.torque, self.order, self.rank]
        return int(sum(x.capacity for x in arrays))


def run_reference_hertz_mindlin(positions: np.ndarray, radii: np.ndarray, device: str, steps: int, dt: float,
                                skin: float, use_graph: bool, *, warmup: int = 20, graph_block: int = 50,
                                **material) -> dict:
    """Time the straightforward step on these particles from rest; ``material`` as
    :class:`HertzMindlinReference`'s keywords (and the box). ``graph_block`` is rounded to a
    multiple of the rebuild period so that every replay of the captured steps starts at a rebuild.
    Should a row in the warm-up want more than the fixed slots, the warm-up starts again with
    that many slots and 2 more, as a straightforward code sizes its slots by the bed."""
    slots = SLOTS
    every = material.get("rebuild_every", REBUILD_EVERY)
    warmup = every * max(1, math.ceil(warmup / every))
    while True:
        ref = HertzMindlinReference(positions, radii, device, dt, skin, slots=slots, **material)
        for _ in range(warmup):
            ref.step()
        dropped, longest = (int(c) for c in ref.overflow.numpy())
        if dropped == 0:
            break
        slots = longest + 2
    dev = ref.device
    block = every * max(1, round(min(graph_block, steps) / every))
    timing = time_steps(ref.step, every * max(1, round(steps / every)), dev, use_graph, block)
    done, wall = timing["steps"], timing.pop("wall_s")
    # where its time goes: a rebuild (sort + list) and a step on the list, timed apart (plain launches)
    phase = {name: 1e3 * time_steps(call, calls, dev, False, 1)["wall_s"] / calls
             for name, call, calls in (("rebuild_ms", ref.rebuild, every), ("move_ms", ref.move, 5 * every))}
    st = ref.state()
    finite = bool(all(np.isfinite(st[k]).all() for k in st))
    count = ref.now["count"].numpy()
    n = ref.n
    out = {
        "kernel": "reference_hertz_mindlin_fixed_slots",
        "device": str(dev),
        "particles": n,
        "dt_s": ref.dt,
        "skin_m": ref.skin,
        "rebuild_every_steps": every,
        "slots_per_particle": ref.slots,
        "listed_partners_per_particle": float(count.mean()) if n else 0.0,
        "listed_partners_max": int(count.max()) if n else 0,
        "partners_dropped": int(ref.overflow.numpy()[0]),  # in the timed steps: rows longer than the slots
        "device_bytes_per_particle": ref.device_bytes() / n,
        **timing,
        **speed(n, done, wall),
        "rebuild_ms": phase["rebuild_ms"],
        "forces_and_integration_ms_per_step": phase["move_ms"],
        "finite": finite,
        "max_speed_m_per_s": float(np.linalg.norm(st["v"], axis=1).max()) if finite and n else float("nan"),
    }
    return out


def main(argv: list[str] | None = None) -> int:
    import json

    args, q, radii, side = lattice_command(__doc__, argv)
    res = run_reference_hertz_mindlin(q, radii, args.device, args.steps, 1e-5, 0.4 * args.radius, not args.no_graph,
                                      shear_modulus=1e6, poisson_ratio=0.38, damping_ratio=0.16, static_friction=0.6,
                                      density=2550.0, box_lower=(0, 0, 0), box_upper=(side, side, 10.0))
    print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
