"""Reference yardstick: a deliberately simple Warp DEM kernel pair (not engine code).

What it is
----------
The cheapest DEM step one can reasonably write in Warp, in the style of Warp's own
``example_dem``:

1. ``wp.HashGrid.build`` of all particle positions, every step (no Verlet list, no skin);
2. one kernel, one thread per particle (in the grid's sorted order, for memory coherence), that
   queries the grid and sums a **linear spring normal force only**,
   ``k (R_i + R_j - d) n`` -- no damping, no friction, no rolling resistance, no contact
   history -- plus the same linear spring against the floor (and, when a box is given, the
   four side walls), and turns it into an acceleration with gravity;
3. a symplectic Euler kernel: ``v += a dt; x += v dt``.

Why
---
warpdem's step does much more (Hertz-Mindlin with damping, tangential springs carried in a
per-pair history, rolling resistance, triangle-mesh tools, a neighbour list with history
carry-over, run monitoring). Comparing its particle-steps per second against this pair on the
same particles, device and dt tells how far the engine is from the "memory-bandwidth floor" of a
hash-grid DEM step, independently of the GPU model. The ratio (warpdem / reference) is what
``bench_soil_bin.py`` reports as ``ratio_to_reference``. It is a benchmark yardstick only: the
physics is not meant to be right (undamped springs oscillate for ever).

Timing: after ``warmup`` steps (kernel compilation, grid allocation), ``steps`` steps are timed.
On CUDA with ``use_graph`` a block of steps (grid build + both launches each) is captured once
with ``wp.ScopedCapture`` and the graph is launched repeatedly; on the CPU (or without graphs)
the kernels are launched one by one.

    python benchmarks/reference_kernels.py --device cpu --particles 5000 --steps 200
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
import warp as wp


@wp.kernel
def reference_spring_forces(
    grid: wp.uint64,
    x: wp.array(dtype=wp.vec3),
    radius: wp.array(dtype=float),
    inv_mass: wp.array(dtype=float),
    stiffness: float,
    query_radius: float,
    box_lower: wp.vec3,
    box_upper: wp.vec3,
    use_walls: int,
    gravity: wp.vec3,
    accel: wp.array(dtype=wp.vec3),
):
    tid = wp.tid()
    i = wp.hash_grid_point_id(grid, tid)  # sorted order: neighbours in the same warp share cells
    xi = x[i]
    ri = radius[i]
    f = wp.vec3(0.0, 0.0, 0.0)
    query = wp.hash_grid_query(grid, xi, query_radius)
    j = wp.int32(0)
    while wp.hash_grid_query_next(query, j):
        if j != i:
            d = xi - x[j]
            dist = wp.length(d)
            overlap = ri + radius[j] - dist
            if overlap > 0.0 and dist > 1.0e-12:
                f = f + (stiffness * overlap / dist) * d
    # floor (z = box_lower.z) as the same linear spring
    o = ri - (xi[2] - box_lower[2])
    if o > 0.0:
        f = f + wp.vec3(0.0, 0.0, stiffness * o)
    if use_walls != 0:
        o = ri - (xi[0] - box_lower[0])
        if o > 0.0:
            f = f + wp.vec3(stiffness * o, 0.0, 0.0)
        o = ri - (box_upper[0] - xi[0])
        if o > 0.0:
            f = f - wp.vec3(stiffness * o, 0.0, 0.0)
        o = ri - (xi[1] - box_lower[1])
        if o > 0.0:
            f = f + wp.vec3(0.0, stiffness * o, 0.0)
        o = ri - (box_upper[1] - xi[1])
        if o > 0.0:
            f = f - wp.vec3(0.0, stiffness * o, 0.0)
    accel[i] = f * inv_mass[i] + gravity


@wp.kernel
def reference_integrate(
    accel: wp.array(dtype=wp.vec3),
    dt: float,
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    vi = v[i] + accel[i] * dt
    v[i] = vi
    x[i] = x[i] + vi * dt


def grid_dims(positions: np.ndarray, cell: float, n: int) -> tuple[int, int, int]:
    """Hash-grid dimensions covering the particles' extent (cells of size ``cell``), shrunk
    uniformly if that would need more than max(2^21, 2 n) cells."""
    ext = positions.max(axis=0) - positions.min(axis=0) if len(positions) else np.ones(3)
    dims = np.maximum(1, np.ceil(ext / cell) + 2).astype(np.float64)
    budget = max(2**21, 2 * n)
    prod = float(np.prod(dims))
    if prod > budget:
        dims = np.maximum(1, np.floor(dims * (budget / prod) ** (1.0 / 3.0)))
    return tuple(int(d) for d in dims)


def time_steps(step: Callable[[], None], steps: int, device, use_graph: bool, block: int) -> dict:
    """Time ``steps`` calls of ``step`` after the caller's warm-up: on CUDA with ``use_graph``, a
    block of ``block`` calls captured once (``wp.ScopedCapture``) and replayed, to whole blocks;
    else plain calls. Returns the steps done, the wall time (s), whether a graph ran, its block
    and, where capture failed, why."""
    dev = wp.get_device(device)
    graph, out = None, {}
    if use_graph and dev.is_cuda:
        try:
            with wp.ScopedCapture(device=dev) as cap:
                for _ in range(block):
                    step()
            graph = cap.graph
            wp.capture_launch(graph)  # one untimed replay: the first launch uploads the graph
            wp.synchronize_device(dev)
        except Exception as exc:  # noqa: BLE001 -- capture unsupported here: plain launches
            graph, out["graph_error"] = None, f"{type(exc).__name__}: {exc}"
            wp.synchronize_device(dev)
    t0 = time.perf_counter()
    if graph is not None:
        launches = max(1, round(steps / block))
        for _ in range(launches):
            wp.capture_launch(graph)
        done = launches * block
    else:
        for _ in range(steps):
            step()
        done = steps
    wp.synchronize_device(dev)
    return {"steps": done, "wall_s": time.perf_counter() - t0, "cuda_graph": graph is not None,
            "graph_block_steps": block if graph is not None else 0, **out}


def speed(particles: int, steps: int, wall: float) -> dict:
    """Particle-steps per second, ms per step and ns per particle-step of ``steps`` steps in ``wall`` s."""
    return {"particle_steps_per_s": particles * steps / wall, "ms_per_step": 1e3 * wall / steps,
            "ns_per_particle_step": 1e9 * wall / (particles * steps)}


def lattice_bed(particles: int, radius: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray, float]:
    """A simple-cubic lattice of spheres (radius ``radius`` x U(0.8, 1.2), m) at spacing 2.05 x
    the largest radius on a square footprint half as deep as wide: positions, radii and the side (m)."""
    rng = np.random.default_rng(seed)
    s = 2.05 * 1.2 * radius
    nx = max(2, int(round((particles / 0.5) ** (1 / 3))))
    nz = int(np.ceil(particles / (nx * nx)))
    g = np.stack(np.meshgrid(np.arange(nx), np.arange(nx), np.arange(nz), indexing="ij"), -1).reshape(-1, 3)
    q = (g[:particles] + 0.5) * s
    return q, radius * rng.uniform(0.8, 1.2, len(q)), nx * s


def run_reference(
    positions: np.ndarray,
    radii: np.ndarray,
    device: str,
    steps: int,
    dt: float,
    stiffness: float,
    use_graph: bool,
    *,
    warmup: int = 20,
    density: float = 2550.0,
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81),
    box_lower: tuple[float, float, float] | None = None,
    box_upper: tuple[float, float, float] | None = None,
    graph_block: int = 50,
) -> dict:
    """Time the reference kernel pair on these particles (m), starting at rest.

    ``stiffness`` (N/m) is the linear normal spring for particle pairs and walls. The floor is
    at ``box_lower[2]`` (default: z = 0); the side walls are used only when both box corners are
    given. Returns particle-steps/s, ms/step and ns per particle-step of the timed steps, plus
    the grid dimensions, whether a CUDA graph was used, and sanity values (finite, max speed).
    """
    q = np.ascontiguousarray(np.asarray(positions, dtype=np.float32).reshape(-1, 3))
    n = len(q)
    r = np.broadcast_to(np.asarray(radii, dtype=np.float32), (n,)).copy()
    dev = wp.get_device(device)
    mass = 4.0 / 3.0 * math.pi * r.astype(np.float64) ** 3 * density
    use_walls = int(box_lower is not None and box_upper is not None)
    lo = wp.vec3(*(box_lower if box_lower is not None else (0.0, 0.0, 0.0)))
    hi = wp.vec3(*(box_upper if box_upper is not None else (0.0, 0.0, 0.0)))
    g = wp.vec3(*gravity)

    x = wp.array(q, dtype=wp.vec3, device=dev)
    v = wp.zeros(n, dtype=wp.vec3, device=dev)
    a = wp.zeros(n, dtype=wp.vec3, device=dev)
    rad = wp.array(r, dtype=float, device=dev)
    inv_m = wp.array((1.0 / mass).astype(np.float32), dtype=float, device=dev)
    cell = 2.0 * float(r.max())  # a contact partner is never further than R_i + R_j <= 2 R_max
    dims = grid_dims(q, cell, n)
    grid = wp.HashGrid(*dims, device=dev)
    k = float(stiffness)
    dtf = float(dt)

    def one_step() -> None:
        grid.build(x, cell)
        wp.launch(reference_spring_forces, dim=n, device=dev,
                  inputs=[grid.id, x, rad, inv_m, k, cell, lo, hi, use_walls, g], outputs=[a])
        wp.launch(reference_integrate, dim=n, device=dev, inputs=[a, dtf], outputs=[x, v])

    for _ in range(max(1, warmup)):  # compile, allocate the grid's buffers
        one_step()
    wp.synchronize_device(dev)

    timing = time_steps(one_step, steps, dev, use_graph, max(1, min(int(graph_block), int(steps))))
    done, wall = timing["steps"], timing.pop("wall_s")

    vel = v.numpy()
    pos = x.numpy()
    finite = bool(np.isfinite(vel).all() and np.isfinite(pos).all())
    m_min = float(mass.min())
    out = {
        "kernel": "reference_linear_spring_hashgrid",
        "device": str(dev),
        "particles": n,
        "dt_s": dtf,
        "stiffness_N_per_m": k,
        # dt as a fraction of the single-contact critical step 2 sqrt(m_min / k)
        "dt_over_critical": dtf / (2.0 * math.sqrt(m_min / k)),
        "grid_dims": list(dims),
        "grid_cell_m": cell,
        **timing,
        **speed(n, done, wall),
        "finite": finite,
        "max_speed_m_per_s": float(np.linalg.norm(vel, axis=1).max()) if finite and n else float("nan"),
    }
    return out


def lattice_command(doc: str, argv: list[str] | None):
    """A reference script's command line (device, particles, steps, radius (m), no graph) and
    its :func:`lattice_bed`: ``(args, positions, radii, side)``."""
    import argparse

    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--particles", type=int, default=5000)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--radius", type=float, default=0.0025)
    ap.add_argument("--no-graph", action="store_true")
    args = ap.parse_args(argv)
    wp.config.quiet = True
    wp.init()
    return (args, *lattice_bed(args.particles, args.radius))


def main(argv: list[str] | None = None) -> int:
    import json

    args, q, radii, side = lattice_command(__doc__, argv)
    # soil seed 001: E = 2 G (1 + nu), E* = E / (2 (1 - nu^2)); k = E* R_min
    e_star = 2 * 1e6 * 1.38 / (2 * (1 - 0.38**2))
    res = run_reference(q, radii, args.device, args.steps, 1e-4, e_star * radii.min(), not args.no_graph,
                        box_lower=(0, 0, 0), box_upper=(side, side, 10.0))
    print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
