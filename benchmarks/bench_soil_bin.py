#!/usr/bin/env python
"""A hoe opener through a settled soil bin of N particles; speed and scaling as JSON.

For each N in ``--particles``:

1. a *settled* polydisperse bed (radius ``--radius`` x uniform(0.8, 1.2), seed-001 soil:
   rho 2550 kg/m^3, G 1 MPa, nu 0.38, e 0.6, mu_s 0.6, mu_r 0.05) in a box of length:width 2:1
   sized so the settled bed is about 0.1 x length deep (at least 10 mean diameters, for small N):
   a jittered simple-cubic lattice at spacing 2.05 x the largest radius (nearly touching) settles
   under gravity with the warpdem solver for ``--settle-steps`` steps (Hertz-Mindlin; default
   max(3000, 4 x the top layer's free-fall time / dt)), then is quenched (every velocity zeroed,
   200 steps to find rest) until its mean speed is below 1 mm/s (at most as many steps again: a
   bed left creeping, 7-15 mm/s at 1-4 M after the first phase alone, makes every particle a
   mover of the list rebuild, which no study starts from). Settled beds are cached as .npz in
   ``--cache`` (key: N, radius, seed, settle steps, recipe version);
2. the timed model: the same bed (zero velocities) plus a narrow hoe opener (steel, E 200 GPa,
   nu 0.3; soil-steel e 0.6, mu_s 0.5, mu_r 0.05; 12 mm wide, 25 mm thick, 45 deg rake) whose
   tip starts ``--lead-in`` (0.1 m) before the bin's start wall (x = 0), mid-width, at half the
   bed depth, and moves at 1 m/s along +x (it enters the soil after 0.1 s, ~1000 steps: the bed,
   restarted without its contact history, first slumps by ~0.4 mm and comes back to rest -- with
   a 10 mm lead-in the timing would see that). dt = 0.3 x
   Rayleigh. ``--warmup`` untimed steps (default: until the tool reaches the bin, + 50), then
   ``--steps`` timed steps with ``solver.advance`` where the
   solver has it (CUDA graphs on CUDA), else a loop of ``solver.step``. The timed steps run in
   ``--samples`` equal chunks; the tool draught is read after each chunk (one small device->host
   copy per chunk) -- it should rise as the tool enters;
   ``steady_mean_draught_N`` is the mean over the second half of the samples;
3. each ``--laws`` soil-soil contact law (from bench_settle.LAWS) on the same settled bed
   (``bonded``: Hertz-Mindlin with bonds formed after the warm-up, as bench_settle does);
4. the reference kernel pair of ``reference_kernels.py`` (hash grid rebuilt every step + a
   linear-spring-only force kernel + symplectic Euler) on the same settled positions and radii,
   same dt and steps; ``ratio_to_reference`` = warpdem particle-steps/s / reference's.
   Reference stiffness k = E*_soil-soil x R_min (E* = E / (2 (1 - nu^2)) = 1.6 MPa, R_min =
   0.8 x radius), which puts dt at ~0.3 of the linear spring's critical step 2 sqrt(m_min/k):
   the same fraction of its stability limit as warpdem's 0.3 x Rayleigh;
5. the straightforward Hertz-Mindlin step of ``reference_hertz_mindlin.py`` (fixed slots, list
   rebuilt every 10 steps, particles sorted by cell, tangential history, no rolling resistance,
   no tool; the step the issue's 6e9 target is 1.5x of) on the same bed, dt, steps and skin;
   ``ratio_to_reference_hertz_mindlin`` = warpdem particle-steps/s / its.

The ``scaling`` entry gives ns per particle-step at each N relative to the smallest N >= 1e5
(or the smallest N when none is that big); flat within 20 % is the target.

    python benchmarks/bench_soil_bin.py --device cpu --particles 3000 6000 --steps 100 --settle-steps 300
    python benchmarks/bench_soil_bin.py --device cuda:0 --out soil_bin_h100.json
    python benchmarks/bench_soil_bin.py --device cuda:0 --particles 1000000 --laws hertz_mindlin jkr bonded
"""
from __future__ import annotations

import argparse
import gc
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_settle import LAWS, law_interaction  # noqa: E402
from common import device_bytes, emit, list_slots, run_header  # noqa: E402
from reference_hertz_mindlin import run_reference_hertz_mindlin  # noqa: E402
from reference_kernels import run_reference  # noqa: E402

import warpdem as wd  # noqa: E402

BED_RECIPE = "soil_bin_v2"  # bump when the bed recipe changes (invalidates the cache)
# the bed counts as settled once its mean speed is below this (m/s); a bed still creeping makes
# every particle a mover and every list rebuild a full one, which no soil bin study starts from
SETTLED_MEAN_SPEED = 1e-3
QUENCH_STEPS = 200  # steps between velocity quenches once the lattice has collapsed

SOIL = dict(density=2550.0, poisson_ratio=0.38, shear_modulus=1.0e6)
SOIL_SOIL = dict(restitution=0.6, static_friction=0.6, rolling_friction=0.05)
STEEL = dict(density=7865.0, poisson_ratio=0.3, youngs_modulus=2.0e11)
SOIL_STEEL = dict(restitution=0.6, static_friction=0.5, rolling_friction=0.05)
TOOL = dict(width_m=0.012, thickness_m=0.025, rake_angle_deg=45.0)
TOOL_SPEED = 1.0  # m/s along +x
# the tool starts this far (m) before the bin: the restarted bed is at rest again when it arrives
LEAD_IN = 0.1
# the step as a fraction of the Rayleigh step, unless a law asks for less (see time_step)
DT_RAYLEIGH_FRACTION = 0.3
ARRIVAL_MARGIN_STEPS = 50  # default warm-up: the steps until the tool reaches the bin, + these
PACKING = 0.58  # assumed settled solid fraction, to size the box
PAIRS = {None: None, "gather": True, "once": False}  # --pairs -> Solver(gather_pairs=...)


# ---------------------------------------------------------------------------------------------
# the bed
# ---------------------------------------------------------------------------------------------


def bin_geometry(n: int, radius: float) -> dict:
    """Box length L, width W = L/2 and expected settled depth H ~ max(0.1 L, 10 mean diameters)."""
    mean_r3 = radius**3 * (1.2**4 - 0.8**4) / (4 * 0.4)  # E[r^3], r = radius x U(0.8, 1.2)
    bulk = n * 4.0 / 3.0 * math.pi * mean_r3 / PACKING
    length = (bulk / 0.05) ** (1.0 / 3.0)  # H = 0.1 L, W = 0.5 L
    depth = 0.1 * length
    if depth < 20.0 * radius:
        depth = 20.0 * radius
        length = math.sqrt(2.0 * bulk / depth)
    return {"length": length, "width": 0.5 * length, "expected_depth": depth}


def lattice_dims(n: int, radius: float) -> tuple[int, int, int, float]:
    """Sites along x, y, z and the spacing (m) of the starting lattice."""
    geo = bin_geometry(n, radius)
    spacing = 2.05 * 1.2 * radius
    nx = max(2, int(round(geo["length"] / spacing)))
    ny = max(2, int(round(geo["width"] / spacing)))
    return nx, ny, int(math.ceil(n / (nx * ny))), spacing


def auto_settle_steps(n: int, radius: float) -> int:
    """max(3000, 4 x the free-fall time of the top layer onto the expected surface / dt): the
    lattice collapses in about one fall time, then the bed needs a few more to come to rest."""
    _, _, nz, spacing = lattice_dims(n, radius)
    fall = max(0.0, nz * spacing - bin_geometry(n, radius)["expected_depth"])
    dt = 0.3 * wd.rayleigh_time_step(0.8 * radius, SOIL["density"], SOIL["shear_modulus"], SOIL["poisson_ratio"])
    return max(3000, int(math.ceil(4.0 * math.sqrt(2.0 * fall / 9.81) / dt)))


def lattice(n: int, radius: float, seed: int) -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
    """Jittered simple-cubic lattice at spacing 2.05 x max radius on the 2:1 footprint; the top
    layer, if partial, is a random subset of its sites. Returns positions, radii, (L, W)."""
    rng = np.random.default_rng(seed)
    nx, ny, nz, spacing = lattice_dims(n, radius)
    per_layer = nx * ny
    full = n // per_layer
    ij = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij"), -1).reshape(-1, 2)
    cells = [np.column_stack([ij, np.full(len(ij), k)]) for k in range(full)]
    rest = n - full * per_layer
    if rest:
        pick = rng.choice(per_layer, rest, replace=False)
        cells.append(np.column_stack([ij[np.sort(pick)], np.full(rest, nz - 1)]))
    g = np.concatenate(cells).astype(np.float64)
    # jitter 2 % of the spacing: the largest spheres (radius 1.2 R) keep a gap of 0.05 - 0.04 > 0
    q = (g + 0.5) * spacing + rng.uniform(-0.02, 0.02, g.shape) * spacing
    radii = radius * rng.uniform(0.8, 1.2, n)
    return q, radii, (nx * spacing, ny * spacing)


def soil_builder(law: str, soil_soil: dict = SOIL_SOIL, law_params: dict | None = None) -> wd.ModelBuilder:
    """The soil and steel materials and their pairs; soil-soil with ``law`` (its LAWS
    parameters unless ``law_params``) and the coefficients ``soil_soil``."""
    b = wd.ModelBuilder(gravity=(0.0, 0.0, -9.81))
    b.add_material(wd.Material("soil", **SOIL, **soil_soil))
    b.add_material(wd.Material("steel", **STEEL))
    ss = soil_soil
    b.set_interaction("soil", "soil", law_interaction(ss["restitution"], ss["static_friction"], ss["rolling_friction"],
                                                      LAWS[law] if law_params is None else law_params))
    st = SOIL_STEEL
    b.set_interaction("soil", "steel", wd.Interaction(st["restitution"], st["static_friction"], st["rolling_friction"]))
    return b


def advance(solver: wd.Solver, state, dt: float, steps: int) -> None:
    if steps <= 0:
        return
    if hasattr(solver, "advance"):
        solver.advance(state, dt, steps)
    else:
        for _ in range(steps):
            solver.step(state, dt)


def surface_height(q: np.ndarray, r: np.ndarray, cell: float) -> float:
    """Median over xy columns (side ``cell``) of the highest particle top: the bed surface (m)."""
    ij = np.floor(q[:, :2] / cell).astype(np.int64)
    ij -= ij.min(axis=0)
    key = ij[:, 0] * (ij[:, 1].max() + 1) + ij[:, 1]
    top = q[:, 2] + r
    order = np.lexsort((top, key))
    k_sorted = key[order]
    last = np.r_[k_sorted[1:] != k_sorted[:-1], True]
    return float(np.median(top[order][last]))


def settled_bed(n: int, radius: float, seed: int, settle_steps: int, device: str, cache: str | None,
                log) -> dict:
    """Settled positions/radii of the bed (from the cache or by settling now) and its geometry."""
    path = None
    if cache:
        os.makedirs(cache, exist_ok=True)
        path = os.path.join(cache, f"{BED_RECIPE}_n{n}_r{radius:g}_seed{seed}_settle{settle_steps}.npz")
        if os.path.isfile(path):
            z = np.load(path)
            bed = {k: z[k] for k in z.files}
            info = json.loads(str(bed.pop("info")))
            log(f"N={n}: settled bed from cache {path}")
            return {"q": bed["q"], "r": bed["r"], **info, "cache": path, "from_cache": True}

    q0, radii, (length, width) = lattice(n, radius, seed)
    b = soil_builder("hertz_mindlin")
    b.add_particles(q0, radii, "soil")
    b.add_box((0.0, 0.0, 0.0), (length, width, max(10.0, 4.0 * q0[:, 2].max())), "soil")
    model = b.finalize(device)
    state = model.state()
    solver = wd.Solver(model)
    dt = 0.3 * model.rayleigh_time_step
    t0 = time.perf_counter()
    advance(solver, state, dt, settle_steps)
    # then quench: zero every velocity, let the bed find its rest for QUENCH_STEPS, until its mean
    # speed is below SETTLED_MEAN_SPEED (at most settle_steps more)
    quenches = 0
    while True:
        speed = np.linalg.norm(state.particle_qd.numpy().astype(np.float64), axis=1)
        if speed.mean() < SETTLED_MEAN_SPEED or quenches * QUENCH_STEPS >= settle_steps:
            break
        state.particle_qd.zero_()
        state.particle_omega.zero_()
        advance(solver, state, dt, QUENCH_STEPS)
        quenches += 1
    wp.synchronize_device(model.device)
    wall = time.perf_counter() - t0
    q = state.particle_q.numpy().astype(np.float64)
    mass = 4.0 / 3.0 * math.pi * radii**3 * SOIL["density"]
    surface = surface_height(q, radii, 4.0 * radius)
    info = {
        "recipe": BED_RECIPE,
        "particles": n,
        "radius_m": radius,
        "seed": seed,
        "settle_steps": settle_steps,
        "settle_quenches": quenches,
        "settle_quench_steps": QUENCH_STEPS,
        "settle_dt_s": dt,
        "settle_wall_s": wall,
        "settle_device": str(model.device),
        "settle_rebuilds": solver.rebuild_count,
        "box_length_m": length,
        "box_width_m": width,
        "lattice_top_m": float(q0[:, 2].max() + radii.max()),
        "surface_m": surface,
        "solid_fraction": float(np.sum(4.0 / 3.0 * math.pi * radii**3) / (length * width * surface)),
        "settled_max_speed_m_per_s": float(speed.max()),
        "settled_mean_speed_m_per_s": float(speed.mean()),
        "settled_kinetic_energy_J": float(0.5 * np.sum(mass * speed**2)),
    }
    log(f"N={n}: settled {settle_steps} steps + {quenches} quenches in {wall:.1f} s, surface {surface:.4f} m, "
        f"mean speed {speed.mean():.3g} m/s, max {speed.max():.3g} m/s")
    if speed.mean() >= SETTLED_MEAN_SPEED:
        log(f"N={n}: WARNING the bed is still moving (mean speed {speed.mean():.3g} m/s): raise --settle-steps")
    del solver, state, model
    gc.collect()
    if path:
        np.savez(path, q=q.astype(np.float32), r=radii, info=json.dumps(info))
    return {"q": q.astype(np.float32), "r": radii, **info, "cache": path, "from_cache": False}


# ---------------------------------------------------------------------------------------------
# the tool
# ---------------------------------------------------------------------------------------------


def log(msg: str) -> None:
    """Progress to stderr (stdout carries the JSON)."""
    print(msg, file=sys.stderr, flush=True)


def bed_for(n: int, radius: float, seed: int, settle_steps: int | None, device: str, cache: str | None) -> dict:
    """:func:`settled_bed` of n particles, settled ``settle_steps`` steps (None: :func:`auto_settle_steps`),
    its progress to stderr."""
    settle = auto_settle_steps(n, radius) if settle_steps is None else settle_steps
    return settled_bed(n, radius, seed, settle, device, cache, log)


def bench_device(name: str | None) -> str:
    """The device ``name``, or None: cuda:0 where CUDA is available, else cpu."""
    return name or ("cuda:0" if wp.is_cuda_available() else "cpu")


def add_bed_arguments(ap: argparse.ArgumentParser, particles: int = 20000, device: str | None = "cpu") -> None:
    """The settled bed's options for a script that runs one bed (see :func:`bed_from_arguments`):
    ``particles`` and ``device`` are their defaults (device None: :func:`bench_device`)."""
    ap.add_argument("--device", default=device,
                    help="default cuda:0 where CUDA is available, else cpu" if device is None else None)
    ap.add_argument("--particles", type=int, default=particles)
    ap.add_argument("--radius", type=float, default=0.0025, help="mean radius (m); radii are x U(0.8, 1.2)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--settle-steps", type=int, default=None,
                    help="default: max(3000, 4 x the lattice's free-fall time / dt), then quenches")
    ap.add_argument("--cache", default=os.path.expanduser("~/.cache/warpdem/bench"),
                    help="folder of cached settled beds ('' = no cache)")


def bed_from_arguments(args: argparse.Namespace) -> dict:
    """The settled bed (from the cache, or settled now) that :func:`add_bed_arguments` describes."""
    return bed_for(args.particles, args.radius, args.seed, args.settle_steps, bench_device(args.device),
                   args.cache or None)


def hoe_mesh(height: float, numpy_only: bool = False) -> tuple[np.ndarray, np.ndarray, str]:
    """Hoe (narrow) opener in its mesh frame (tip at the origin, trailing to -x, in z >= 0):
    warpdem.scenes.openers.HoeOpener where trimesh imports, else the same parallelogram prism
    built with numpy (8 vertices, 12 outward-wound triangles)."""
    if not numpy_only:
        try:
            from warpdem.scenes import openers
        except ImportError:  # no trimesh (the GPU machine): the numpy prism below is the same shape
            pass
        else:
            v, idx = openers.mesh_arrays(openers.HoeOpener(height_m=height, **TOOL).mesh())
            return v.astype(np.float64), idx, "warpdem.scenes.openers.HoeOpener"
    a = math.radians(TOOL["rake_angle_deg"])
    base = TOOL["thickness_m"] / math.sin(a)
    run = height / math.tan(a)
    xz = np.array([(0.0, 0.0), (-base, 0.0), (-base - run, height), (-run, height)])
    hw = 0.5 * TOOL["width_m"]
    # vertices 0-3 at y = -hw, 4-7 at y = +hw; the profile runs clockwise seen from +y
    v = np.array([(x, -hw, z) for x, z in xz] + [(x, hw, z) for x, z in xz])
    tris = [(0, 1, 2), (0, 2, 3),  # y = -hw side
            (4, 6, 5), (4, 7, 6),  # y = +hw side
            (0, 4, 5), (0, 5, 1),  # bottom
            (1, 5, 6), (1, 6, 2),  # rear face
            (2, 6, 7), (2, 7, 3),  # top
            (3, 7, 4), (3, 4, 0)]  # front (rake) face
    tri = np.array(tris)
    # make every triangle face away from the centroid (robust to the hand-written order)
    c = v.mean(axis=0)
    p0, p1, p2 = v[tri[:, 0]], v[tri[:, 1]], v[tri[:, 2]]
    flip = np.einsum("ij,ij->i", np.cross(p1 - p0, p2 - p0), (p0 + p1 + p2) / 3.0 - c) < 0.0
    tri[flip] = tri[flip][:, [0, 2, 1]]
    return v, tri.astype(np.int32).reshape(-1), "numpy prism"


# ---------------------------------------------------------------------------------------------
# measuring
# ---------------------------------------------------------------------------------------------


def bin_model(bed: dict, law: str, device: str, numpy_mesh: bool, lead_in: float) -> tuple[wd.Model, dict]:
    """The timed model: the settled bed in its box and the hoe, with the tool's description."""
    b, tool = bin_builder(bed, law, numpy_mesh, lead_in)
    return b.finalize(device), tool


def bin_builder(bed: dict, law: str, numpy_mesh: bool, lead_in: float) -> tuple[wd.ModelBuilder, dict]:
    """The builder of :func:`bin_model`'s model (one world), with the tool's description."""
    width, surface = bed["box_width_m"], bed["surface_m"]
    depth = 0.5 * surface  # tool working depth: half the bed depth (floor at z = 0)
    tool_height = max(0.2, 1.2 * surface)
    verts, idx, mesh_source = hoe_mesh(tool_height, numpy_only=numpy_mesh)
    b = soil_builder(law)
    b.add_particles(bed["q"], bed["r"], "soil")
    b.add_box((0.0, 0.0, 0.0), (bed["box_length_m"], width, max(10.0, 4.0 * surface)), "soil")
    b.add_mesh(verts, idx, "steel", position=(-lead_in, 0.5 * width, surface - depth),
               motion=[wd.MotionSegment(0.0, linear_velocity=(TOOL_SPEED, 0.0, 0.0))], name="hoe")
    tool = {"mesh": mesh_source, "triangles": len(idx) // 3, "height_m": tool_height, "depth_m": depth,
            "speed_m_per_s": TOOL_SPEED, **TOOL, "tip_start_m": [-lead_in, 0.5 * width, surface - depth],
            "enters_bin_at_s": lead_in / TOOL_SPEED}
    return b, tool


def arrival_warmup(lead_in: float, dt: float) -> int:
    """Steps until the tool reaches the bin's start wall, + ARRIVAL_MARGIN_STEPS."""
    return int(math.ceil(lead_in / TOOL_SPEED / dt)) + ARRIVAL_MARGIN_STEPS


def time_step(bed: dict, laws: list[str], lead_in: float, device: str) -> float:
    """The step (s) every law of ``laws`` runs at: DT_RAYLEIGH_FRACTION of the Rayleigh step,
    or the shortest the engine allows for one of them (its critical step, JKR and bonds), so
    that the laws are timed on the same pass. Both steps depend on the smallest particles only:
    a model of those few tells."""
    smallest = np.argsort(bed["r"])[:8]
    few = {**bed, "q": bed["q"][smallest], "r": bed["r"][smallest]}
    steps = []
    for law in laws:
        model, _ = bin_model(few, law, device, True, lead_in)
        # engines before the critical time step have no max_time_step (A/B runs of old revisions)
        steps.append(min(DT_RAYLEIGH_FRACTION * model.rayleigh_time_step,
                         getattr(wd.Solver(model), "max_time_step", math.inf)))
    return min(steps)


def run_law(bed: dict, law: str, device: str, steps: int, warmup: int | None, samples: int, profile_steps: int,
            numpy_mesh: bool, lead_in: float, log, dt: float, skin: float | None = None,
            gather_pairs: bool | None = None) -> dict:
    n = len(bed["q"])
    model, tool = bin_model(bed, law, device, numpy_mesh, lead_in)
    state = model.state()
    solver = wd.Solver(model, skin=skin, gather_pairs=gather_pairs)
    if warmup is None:
        warmup = arrival_warmup(lead_in, dt)

    samples = max(1, min(samples, steps))
    chunk = steps // samples
    # warm-up: compile, first list build; the last pieces have the timed chunk size, so a solver
    # that captures a CUDA graph per step count has captured the timed one already
    t_w = time.perf_counter()
    if warmup >= chunk:
        advance(solver, state, dt, warmup % chunk)
        for _ in range(warmup // chunk):
            advance(solver, state, dt, chunk)
    else:
        advance(solver, state, dt, warmup)
    bonds, post_bond = 0, 0
    if law == "bonded":
        # bonds form after the warm-up (as bench_settle does); form_bonds replaces the state's bond
        # arrays, so one more untimed chunk lets a graph-capturing solver re-capture untimed
        bonds = solver.form_bonds(state, gap=solver.skin)
        post_bond = chunk
        advance(solver, state, dt, post_bond)
    wp.synchronize_device(model.device)
    warm_wall = time.perf_counter() - t_w

    rebuilds0 = solver.rebuild_count
    relists0 = getattr(solver, "mesh_relist_count", 0)  # the reference solver and older engines: none
    times, draught, vertical = [], [], []
    t0 = time.perf_counter()
    for _ in range(samples):
        advance(solver, state, dt, chunk)
        f = state.mesh_force(model)[0]  # synchronises
        times.append(state.time)
        draught.append(-float(f[0]))  # force against travel, N
        vertical.append(float(f[2]))
    wall = time.perf_counter() - t0
    timed = samples * chunk
    rebuilds = solver.rebuild_count - rebuilds0
    relists = getattr(solver, "mesh_relist_count", 0) - relists0
    bytes_model, bytes_state, bytes_solver = device_bytes(model, state, solver)

    q = state.particle_q.numpy()
    finite = bool(np.isfinite(q).all())
    half = len(draught) // 2
    res = {
        "benchmark": "soil_bin_hoe",
        "law": law,
        "bonds": bonds,
        "particles": n,
        "device": str(model.device),
        "device_name": model.device.name,
        "uses_advance": hasattr(solver, "advance"),
        "dt_s": dt,
        "rayleigh_time_step_s": model.rayleigh_time_step,
        # null where no contact is stiff at rest (Hertz-Mindlin) or the engine predates the critical step
        "critical_time_step_s": model.describe().get("critical_time_step_s"),
        "warmup_steps": warmup,
        "post_bond_warmup_steps": post_bond,
        "warmup_wall_s": warm_wall,
        "steps": timed,
        "samples": samples,
        "particle_steps_per_s": n * timed / wall,
        "ms_per_step": 1e3 * wall / timed,
        "ns_per_particle_step": 1e9 * wall / (n * timed),
        "list_rebuilds": rebuilds,
        "mesh_relists": relists,
        "skin_m": solver.skin,
        "gather_pairs": not solver._pairs_once,
        "slots_per_particle": list_slots(state) / n,  # contact-list storage, either layout
        "row_layouts": getattr(solver, "row_layout_count", None),
        "row_spills": getattr(solver, "row_spill_count", None),  # engines before the spill chunks: None
        "device_bytes_per_particle": (bytes_model + bytes_state + bytes_solver) / n,
        "device_bytes_per_particle_split": {"model": bytes_model / n, "state": bytes_state / n,
                                            "solver": bytes_solver / n},
        "tool": {**tool, "tip_end_m": [TOOL_SPEED * state.time - lead_in, *tool["tip_start_m"][1:]]},
        "draught_trace": {"time_s": times, "draught_N": draught, "vertical_N": vertical},
        "steady_mean_draught_N": float(np.mean(draught[half:])) if draught else float("nan"),
        "steady_mean_vertical_N": float(np.mean(vertical[half:])) if vertical else float("nan"),
        "finite": finite,
    }
    if law == "bonded":
        res["bonds_broken"] = state.bonds_broken

    # phase split from a separate synchronised run of step(), where the solver offers it
    if profile_steps > 0 and hasattr(solver, "profile") and isinstance(getattr(solver, "timings", None), dict):
        try:
            solver.profile = True
            solver.timings = {k: 0.0 for k in solver.timings}
            for _ in range(profile_steps):
                solver.step(state, dt)
            res["profile_steps"] = profile_steps
            res["phase_ms_per_step"] = {k: 1e3 * v / profile_steps for k, v in solver.timings.items()}
        except Exception as exc:  # noqa: BLE001 -- a profiling failure must not lose the timing
            res["profile_error"] = f"{type(exc).__name__}: {exc}"
        finally:
            solver.profile = False
    log(f"N={n} {law}: {res['particle_steps_per_s']:.3g} particle-steps/s, {res['ms_per_step']:.3f} ms/step, "
        f"{rebuilds} rebuilds, draught {res['steady_mean_draught_N']:.3g} N")
    del solver, state, model
    gc.collect()
    return res


def reference_stiffness(radii: np.ndarray) -> float:
    """k = E* R_min (N/m), E* = E / (2 (1 - nu^2)) of the soil-soil pair, E = 2 G (1 + nu)."""
    e = 2.0 * SOIL["shear_modulus"] * (1.0 + SOIL["poisson_ratio"])
    e_star = e / (2.0 * (1.0 - SOIL["poisson_ratio"] ** 2))
    return e_star * float(np.min(radii))


def scaling(entries: list[dict], key: str = "ns_per_particle_step") -> dict:
    by_n = {e["particles"]: e[key] for e in entries}
    if not by_n:
        return {}
    big = [n for n in by_n if n >= 100_000]
    base = min(big) if big else min(by_n)
    rel = {str(n): by_n[n] / by_n[base] for n in sorted(by_n)}
    spread = max(rel.values()) / min(rel.values())
    return {
        "baseline_particles": base,
        "baseline_at_least_1e5": bool(big),
        "ns_per_particle_step": {str(n): by_n[n] for n in sorted(by_n)},
        "relative": rel,
        "max_over_min": spread,
        "flat_within_20pct": bool(all(abs(r - 1.0) <= 0.2 for r in rel.values())),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default=None, help="default cuda:0 where CUDA is available, else cpu")
    ap.add_argument("--particles", type=int, nargs="+", default=[100_000, 1_000_000, 4_000_000])
    ap.add_argument("--radius", type=float, default=0.0025, help="mean radius (m); radii are x U(0.8, 1.2)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--settle-steps", type=int, default=None,
                    help="default: max(3000, 4 x the lattice's free-fall time / dt), then quenches (see above)")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--warmup", type=int, default=None,
                    help="untimed steps first (default: until the tool reaches the bin, + 50)")
    ap.add_argument("--samples", type=int, default=20, help="draught samples (timed chunks) over the timed steps")
    ap.add_argument("--profile-steps", type=int, default=-1,
                    help="steps of the synchronised phase-split run per law (default steps/4; 0: none)")
    ap.add_argument("--laws", nargs="+", default=["hertz_mindlin"], choices=sorted(LAWS))
    ap.add_argument("--skin", type=float, default=None, help="Verlet skin (m); default the engine's")
    ap.add_argument("--pairs", choices=["gather", "once"], default=None,
                    help="gather: every pair twice, no atomics; once: each pair once, the partner's force by "
                         "atomics (Solver(gather_pairs=...)); default the engine's (once)")
    ap.add_argument("--no-reference", action="store_true",
                    help="skip the references: the simple kernel pair and the straightforward Hertz-Mindlin step")
    ap.add_argument("--no-graph", action="store_true", help="reference: plain launches even on CUDA")
    ap.add_argument("--lead-in", type=float, default=LEAD_IN,
                    help="the tool tip starts this far (m) before the bin's start wall (x = 0)")
    ap.add_argument("--numpy-mesh", action="store_true", help="build the hoe with numpy, not warpdem.scenes.openers")
    ap.add_argument("--cache", default=os.path.expanduser("~/.cache/warpdem/bench"),
                    help="folder of cached settled beds ('' = no cache)")
    ap.add_argument("--out", help="write the JSON here as well as to stdout")
    args = ap.parse_args(argv)
    wp.config.quiet = True
    wp.init()
    args.device = bench_device(args.device)
    profile_steps = max(1, args.steps // 4) if args.profile_steps < 0 else args.profile_steps

    beds, results, references, references_hm = [], [], [], []
    if not args.no_reference:
        # the straightforward Hertz-Mindlin step's soil: the soil-soil pair's, beta as the engine
        # solves it (an ODE solve, about 1 s: once per run, not at import)
        soil_reference = dict(**SOIL, static_friction=SOIL_SOIL["static_friction"],
                              damping_ratio=wd.materials.damping_ratio(SOIL_SOIL["restitution"]))
    for n in args.particles:
        bed = bed_for(n, args.radius, args.seed, args.settle_steps, args.device, args.cache or None)
        beds.append({k: v for k, v in bed.items() if k not in ("q", "r")})
        dt = time_step(bed, args.laws, args.lead_in, args.device)
        runs = [run_law(bed, law, args.device, args.steps, args.warmup, args.samples, profile_steps, args.numpy_mesh,
                        args.lead_in, log, dt, args.skin, PAIRS[args.pairs]) for law in args.laws]
        ref = None
        if not args.no_reference:
            dev = wp.get_device(args.device)
            ref = run_reference(bed["q"], bed["r"], args.device, runs[0]["steps"], dt, reference_stiffness(bed["r"]),
                                use_graph=dev.is_cuda and not args.no_graph, warmup=runs[0]["warmup_steps"],
                                density=SOIL["density"], box_lower=(0.0, 0.0, 0.0),
                                box_upper=(bed["box_length_m"], bed["box_width_m"], 10.0))
            references.append(ref)
            log(f"N={n} reference: {ref['particle_steps_per_s']:.3g} particle-steps/s, "
                f"{ref['ms_per_step']:.3f} ms/step (graph: {ref['cuda_graph']})")
            ref_hm = run_reference_hertz_mindlin(
                bed["q"], bed["r"], args.device, runs[0]["steps"], dt, runs[0]["skin_m"],
                use_graph=dev.is_cuda and not args.no_graph, warmup=runs[0]["warmup_steps"], **soil_reference,
                box_lower=(0.0, 0.0, 0.0), box_upper=(bed["box_length_m"], bed["box_width_m"], 10.0))
            references_hm.append(ref_hm)
            log(f"N={n} straightforward Hertz-Mindlin: {ref_hm['particle_steps_per_s']:.3g} particle-steps/s, "
                f"{ref_hm['ms_per_step']:.3f} ms/step, {ref_hm['partners_dropped']} partners dropped")
        for res in runs:
            if ref is not None:
                res["reference_particle_steps_per_s"] = ref["particle_steps_per_s"]
                res["ratio_to_reference"] = res["particle_steps_per_s"] / ref["particle_steps_per_s"]
                res["ratio_to_reference_hertz_mindlin"] = res["particle_steps_per_s"] / ref_hm["particle_steps_per_s"]
            results.append(res)
        del bed
        gc.collect()

    doc = {
        **run_header(),
        "device": args.device,
        "beds": beds,
        "results": results,
        "references": references,
        "references_hertz_mindlin": references_hm,
        "scaling": {
            **{law: scaling([r for r in results if r["law"] == law]) for law in args.laws},
            **({"reference": scaling(references)} if references else {}),
            **({"reference_hertz_mindlin": scaling(references_hm)} if references_hm else {}),
        },
    }
    emit(doc, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
