#!/usr/bin/env python
"""warpdem against LIGGGHTS on the CPU: the same hoe-opener pass through the same settled bed.

What is compared
----------------
1. One polydisperse bed (default 20 000 spheres, radius 2.5 mm +-20 % uniform) of seed 001 soil
   (rho = 2550 kg/m^3, G = 1 MPa, E = 2 G (1 + nu), nu = 0.38, soil-soil e = 0.6, mu_s = 0.6,
   mu_r = 0.05 CDT) is settled once with warpdem on the CPU, from a jittered lattice dropped into
   a steel box (floor and four walls; steel E = 200 GPa, nu = 0.3, soil-steel e = 0.6,
   mu_s = 0.5, mu_r = 0.05). The settled positions and radii are cached as .npz
   (``~/.cache/warpdem/``), so reruns skip the settle.
2. That bed (positions, radii, zero velocities) is written to a LIGGGHTS data file, the box to
   ``fix wall/gran`` planes, a hoe (narrow) opener from :mod:`warpdem.scenes.openers` to an
   ASCII STL (metres), and a LIGGGHTS input script with the same contact model (Hertz, tangential
   history, CDT rolling friction, no tension), dt (0.3 x Rayleigh), gravity and Verlet skin
   (warpdem's default, 0.5 x the smallest radius, rebuilt once a particle moved skin/2).
3. The tool moves at 1 m/s in +x, its tip at half the bed height, for ``--steps`` steps in
   both codes. LIGGGHTS' own "Loop time" times its pass (one MPI process, OMP_NUM_THREADS=1;
   ``--mpi 2`` adds a 2-process run); warpdem times only the pass (its kernels are compiled by a
   throw-away warm-up run on a fresh state first). Warp runs CPU kernels on one thread. The
   two codes alternate, ``--repeats`` passes each, and the fastest of each is reported (all
   times are kept), so load from other processes hits both alike.
4. Physics check: the mean draught (-F_x on the tool, N) over the last half of the pass, from
   both codes, sampled every ``--sample-every`` steps in both.

Damping: LIGGGHTS' Hertz model takes its damping ratio from restitution with the linear
spring-dashpot formula beta = ln e / sqrt(ln^2 e + pi^2) (as EDEM does), so warpdem is run with
``restitution_model="edem"`` by default to model the same contact; ``--restitution-model exact``
uses warpdem's own default instead (it does not change the cost).

SI units throughout (m, kg, s, N, Pa). Output is JSON (stdout and ``--out``).

    python benchmarks/bench_liggghts.py --particles 4000 --steps 500 --out /tmp/small.json
    python benchmarks/bench_liggghts.py            # 20 000 particles, writes benchmarks/results/cpu_liggghts.json
    python benchmarks/bench_liggghts.py --mpi 2    # also LIGGGHTS on two MPI processes
"""
from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import warp as wp

import warpdem as wd
from warpdem.scenes.openers import HoeOpener, mesh_arrays

REPO = Path(__file__).resolve().parent.parent

# --- materials (seed 001 soil, steel tool and box) -------------------------------------------
SOIL = dict(density=2550.0, shear_modulus=1.0e6, poisson_ratio=0.38)
STEEL = dict(density=7865.0, youngs_modulus=200.0e9, poisson_ratio=0.3)
SOIL_SOIL = dict(restitution=0.6, static_friction=0.6, rolling_friction=0.05)
SOIL_STEEL = dict(restitution=0.6, static_friction=0.5, rolling_friction=0.05)
GRAVITY = 9.81  # m/s^2, along -z

TOOL_SPEED = 1.0  # m/s along +x
PACKING = 0.6  # solid fraction assumed only to size the box for N particles
BED_CACHE_VERSION = 1  # bump when the settle procedure changes


def youngs(m: dict) -> float:
    """E (Pa) of a material dict giving E or G."""
    return m.get("youngs_modulus") or 2.0 * m["shear_modulus"] * (1.0 + m["poisson_ratio"])


# --- the settled bed ------------------------------------------------------------------------
@dataclass
class Bed:
    q: np.ndarray  # (n, 3) positions, m (float32 values, as warpdem holds them)
    r: np.ndarray  # (n,) radii, m
    lx: float  # box inner length (x), m; the box spans [0, lx] x [0, ly], floor z = 0
    ly: float
    surface_z: float  # mean height of the bed's top surface, m
    settle_steps: int
    settle_max_speed: float  # largest particle speed at the end of the settle, m/s
    cached: bool = False


def box_size(n: int, radius: float) -> tuple[float, float]:
    """Box length and width (m) so that n spheres settle to a bed ~W/2 high in a 4W x W box."""
    mean_r3 = radius**3 * (1.2**4 - 0.8**4) / (4 * 0.4)  # E[r^3] for r uniform in [0.8R, 1.2R]
    bulk = n * 4.0 / 3.0 * math.pi * mean_r3 / PACKING
    w = (bulk / 2.0) ** (1.0 / 3.0)  # 4W * W * W/2 = 2 W^3
    return 4.0 * w, w


def soil_builder(restitution_model: str) -> wd.ModelBuilder:
    b = wd.ModelBuilder(gravity=(0.0, 0.0, -GRAVITY), restitution_model=restitution_model)
    b.add_material(wd.Material("soil", **SOIL))
    b.add_material(wd.Material("steel", **STEEL))
    b.set_interaction("soil", "soil", wd.Interaction(**SOIL_SOIL))
    b.set_interaction("soil", "steel", wd.Interaction(**SOIL_STEEL))
    return b


def surface_height(q: np.ndarray, r: np.ndarray, lx: float, ly: float, cell: float) -> float:
    """Mean over (x, y) cells of the highest particle top: the bed's surface height, m."""
    ix = np.clip((q[:, 0] / cell).astype(int), 0, int(lx / cell))
    iy = np.clip((q[:, 1] / cell).astype(int), 0, int(ly / cell))
    key = ix * (int(ly / cell) + 1) + iy
    top = np.full(key.max() + 1, -np.inf)
    np.maximum.at(top, key, q[:, 2] + r)
    return float(top[np.isfinite(top)].mean())


def settle_bed(n: int, radius: float, seed: int, max_steps: int, restitution_model: str,
               cache_dir: Path) -> Bed:
    """Drop a jittered lattice into the box and settle it with warpdem on the CPU (cached)."""
    lx, ly = box_size(n, radius)
    path = cache_dir / f"bench_liggghts_bed_n{n}_r{radius:g}_s{seed}_{restitution_model}_v{BED_CACHE_VERSION}.npz"
    if path.exists():
        d = np.load(path)
        return Bed(d["q"], d["r"], float(d["lx"]), float(d["ly"]), float(d["surface_z"]),
                   int(d["settle_steps"]), float(d["settle_max_speed"]), cached=True)

    rng = np.random.default_rng(seed)
    r = radius * rng.uniform(0.8, 1.2, n)
    spacing = 2.0 * 1.2 * radius * 1.05  # dense but non-overlapping for the largest spheres
    nx, ny = int(lx / spacing), int(ly / spacing)
    nz = math.ceil(n / (nx * ny))
    g = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"), -1).reshape(-1, 3)
    g = g[np.lexsort((g[:, 1], g[:, 0], g[:, 2]))][:n]  # fill from the bottom layer up
    gap = spacing - 2.0 * 1.2 * radius
    q = (g + 0.5) * spacing + rng.uniform(-0.4, 0.4, g.shape) * gap
    q[:, 0] += 0.5 * (lx - nx * spacing)
    q[:, 1] += 0.5 * (ly - ny * spacing)

    b = soil_builder(restitution_model)
    b.add_particles(q, r, "soil", velocities=rng.normal(0.0, 0.01, q.shape))  # break the lattice symmetry
    b.add_box((0.0, 0.0, 0.0), (lx, ly, 1.0), "steel")
    model = b.finalize("cpu")
    state = model.state()
    solver = wd.Solver(model)
    dt = 0.3 * model.rayleigh_time_step
    chunk, steps, vmax = 250, 0, math.inf
    print(f"settling {n} particles (at most {max_steps} steps) ...", file=sys.stderr)
    t0 = time.perf_counter()
    while steps < max_steps:
        advance(solver, state, dt, chunk)
        steps += chunk
        vmax = float(np.linalg.norm(state.particle_qd.numpy(), axis=1).max())
        # settled: nothing moves faster than 1 cm/s after the fall (~0.3 s)
        if steps * dt > 0.3 and vmax < 0.01:
            break
    print(f"settled in {steps} steps ({time.perf_counter() - t0:.0f} s), max speed {vmax:.3g} m/s", file=sys.stderr)
    qs = state.particle_q.numpy().astype(np.float64)
    surf = surface_height(qs, r, lx, ly, cell=4.0 * radius)
    cache_dir.mkdir(parents=True, exist_ok=True)
    np.savez(path, q=qs, r=r, lx=lx, ly=ly, surface_z=surf, settle_steps=steps, settle_max_speed=vmax)
    return Bed(qs, r, lx, ly, surf, steps, vmax)


def advance(solver: wd.Solver, state: wd.State, dt: float, steps: int) -> None:
    """``steps`` steps, through ``Solver.advance`` where the engine has it."""
    if hasattr(solver, "advance"):
        solver.advance(state, dt, steps)
    else:
        for _ in range(steps):
            solver.step(state, dt)


# --- the tool -------------------------------------------------------------------------------
@dataclass
class Tool:
    vertices: np.ndarray  # (nv, 3) in the mesh frame (tip at the origin), m
    indices: np.ndarray  # (3 nt,) triangle vertex indices
    position: np.ndarray  # initial world position of the tip, m
    opener: HoeOpener
    depth: float  # tip below the bed surface, m


def make_tool(bed: Bed) -> Tool:
    """Hoe opener (12 mm wide, 25 mm thick, 45 deg rake), tip at half the bed height, starting
    with its tip on the rear wall (x = 0) so it enters the bed during the pass. Its height is
    cut to 1.5 x the bed height (it only has to stand clear of the heaved soil) to keep the
    LIGGGHTS domain small."""
    opener = HoeOpener(width_m=0.012, thickness_m=0.025, rake_angle_deg=45.0, height_m=1.5 * bed.surface_z)
    v, idx = mesh_arrays(opener.mesh())
    depth = 0.5 * bed.surface_z
    pos = np.array([0.0, 0.5 * bed.ly, bed.surface_z - depth])
    return Tool(v.astype(np.float64), idx, pos, opener, depth)


def write_stl(path: Path, vertices: np.ndarray, indices: np.ndarray) -> None:
    """ASCII STL (metres), facets wound as the mesh (outward)."""
    tri = vertices[indices.reshape(-1, 3)]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    lines = ["solid tool"]
    for t, nv in zip(tri, nrm):
        lines.append(f"  facet normal {nv[0]:.9e} {nv[1]:.9e} {nv[2]:.9e}")
        lines.append("    outer loop")
        lines.extend(f"      vertex {p[0]:.9e} {p[1]:.9e} {p[2]:.9e}" for p in t)
        lines.append("    endloop")
        lines.append("  endfacet")
    lines.append("endsolid tool")
    path.write_text("\n".join(lines) + "\n")


# --- LIGGGHTS -------------------------------------------------------------------------------
def ensure_liggghts() -> tuple[str | None, str]:
    """Path of the liggghts binary (installing Debian's package if missing) and a note."""
    exe = shutil.which("liggghts")
    if exe:
        return exe, ""
    cmd = ["apt-get", "install", "-y", "liggghts"]
    if os.geteuid() != 0:
        if not shutil.which("sudo"):
            return None, "liggghts not found and not root without sudo: cannot apt-get install liggghts"
        cmd = ["sudo", "-n", *cmd]
    print(f"liggghts not found: running {' '.join(cmd)}", file=sys.stderr)
    p = subprocess.run(cmd, capture_output=True, text=True)
    exe = shutil.which("liggghts")
    if p.returncode != 0 or not exe:
        msg = f"FAILED to install liggghts ({' '.join(cmd)} -> rc {p.returncode}): {p.stderr.strip()[-500:]}"
        print(msg, file=sys.stderr)
        return None, msg
    return exe, "installed with apt-get"


def _f(x: float) -> str:
    """Shortest exact decimal of a float (numpy scalars included) for LIGGGHTS input."""
    return repr(float(x))


def write_liggghts_inputs(work: Path, bed: Bed, tool: Tool, dt: float, skin: float, steps: int,
                          sample_every: int, thermo_every: int) -> None:
    """bed.data, tool.stl and in.tool in ``work``."""
    work.mkdir(parents=True, exist_ok=True)
    world = tool.vertices + tool.position
    write_stl(work / "tool.stl", world, tool.indices)

    # the domain holds the walls, the heaved soil and the tool over its whole pass (LIGGGHTS
    # loses mesh elements and particles that leave a fixed-boundary domain)
    travel = TOOL_SPEED * dt * steps
    m = 4.0 * bed.r.max()
    lo = np.minimum(world.min(0), 0.0) - m
    hi = np.maximum(world.max(0) + [travel, 0, 0], [bed.lx, bed.ly, 2.0 * bed.surface_z]) + m
    hi[2] = max(hi[2], bed.q[:, 2].max() + 0.05)
    n = len(bed.r)
    rows = [f"{i + 1} 1 {_f(2.0 * r)} {_f(SOIL['density'])} {_f(x)} {_f(y)} {_f(z)}"
            for i, (r, (x, y, z)) in enumerate(zip(bed.r.tolist(), bed.q.tolist()))]
    (work / "bed.data").write_text(
        "LIGGGHTS data file: settled warpdem bed (SI units)\n\n"
        f"{n} atoms\n2 atom types\n\n"
        f"{_f(lo[0])} {_f(hi[0])} xlo xhi\n{_f(lo[1])} {_f(hi[1])} ylo yhi\n{_f(lo[2])} {_f(hi[2])} zlo zhi\n\n"
        "Atoms\n\n" + "\n".join(rows) + "\n"
    )

    e_soil, e_steel = youngs(SOIL), youngs(STEEL)
    ss, st = SOIL_SOIL, SOIL_STEEL

    def per_type_pair(key: str) -> str:
        # LIGGGHTS' 2 x 2 matrix: soil-soil, soil-steel, steel-soil, steel-steel (the soil-steel values)
        return " ".join(_f(v) for v in (ss[key], st[key], st[key], st[key]))

    # one contact model string for pairs, walls and the mesh; limitForce on = no tension from
    # the damper (warpdem clamps F_n at 0)
    # (LIGGGHTS 3.8 wants the limitForce setting after the wall geometry in fix wall/gran)
    model = "model hertz tangential history rolling_friction cdt"
    walls = "\n".join(
        f"fix wall{k} all wall/gran {model} primitive type 2 {plane} {_f(pos)} limitForce on"
        for k, (plane, pos) in enumerate([("zplane", 0.0), ("xplane", 0.0), ("xplane", bed.lx),
                                          ("yplane", 0.0), ("yplane", bed.ly)])
    )
    (work / "in.tool").write_text(f"""\
# hoe-opener pass through a settled bed: LIGGGHTS side of benchmarks/bench_liggghts.py (SI units)
atom_style      granular
atom_modify     map array
boundary        f f f
newton          off
communicate     single vel yes
units           si
# soil E = 2.8 MPa and steel E = 200 GPa lie outside LIGGGHTS' default sanity range for SI
soft_particles  yes
hard_particles  yes
processors      * 1 1

read_data       bed.data

# Verlet skin = warpdem's default (0.5 x smallest radius); rebuild as soon as any particle
# moved skin/2 (delay 0, check every step), warpdem's criterion
neighbor        {_f(skin)} bin
neigh_modify    delay 0 every 1 check yes

# type 1 soil, type 2 steel (walls, tool)
fix m1 all property/global youngsModulus peratomtype {_f(e_soil)} {_f(e_steel)}
fix m2 all property/global poissonsRatio peratomtype {_f(SOIL['poisson_ratio'])} {_f(STEEL['poisson_ratio'])}
fix m3 all property/global coefficientRestitution peratomtypepair 2 {per_type_pair('restitution')}
fix m4 all property/global coefficientFriction peratomtypepair 2 {per_type_pair('static_friction')}
fix m5 all property/global coefficientRollingFriction peratomtypepair 2 {per_type_pair('rolling_friction')}

pair_style      gran {model} limitForce on
pair_coeff      * *

timestep        {_f(dt)}
fix gravi all gravity {_f(GRAVITY)} vector 0.0 0.0 -1.0

# the box: floor and four side walls, as warpdem's add_box
{walls}

# the tool: hoe opener (world coordinates at t = 0), moving at {TOOL_SPEED} m/s in +x;
# mesh/surface/stress sums the particle forces on it (f_tool[1..3], N)
fix tool all mesh/surface/stress file tool.stl type 2
fix toolwall all wall/gran {model} mesh n_meshes 1 meshes tool limitForce on
fix toolmove all move/mesh mesh tool linear {_f(TOOL_SPEED)} 0.0 0.0

fix integr all nve/sphere

# draught samples every {sample_every} steps (the same steps warpdem samples)
fix ftool all ave/time {sample_every} 1 {sample_every} f_tool[1] f_tool[2] f_tool[3] file force.txt

thermo_style    custom step atoms ke f_tool[1] cpu
thermo          {thermo_every}
thermo_modify   lost ignore norm no

run             {steps}
""")


def run_liggghts(exe: str, work: Path, procs: int, steps: int) -> dict:
    """Run in.tool in ``work`` on ``procs`` MPI processes; parse LIGGGHTS' timing and forces."""
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [exe, "-in", "in.tool", "-log", f"log.{procs}.lammps"]
    if procs > 1:
        mpirun = shutil.which("mpirun")
        if not mpirun:
            return {"procs": procs, "skipped": "mpirun not found"}
        cmd = [mpirun, "-np", str(procs), *cmd]
        if os.geteuid() == 0:  # Open MPI refuses root unless told
            env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    force = work / "force.txt"
    force.unlink(missing_ok=True)
    print(f"running {' '.join(cmd)} in {work} ...", file=sys.stderr)
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=work, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    out = p.stdout + p.stderr
    (work / f"stdout.{procs}.txt").write_text(out)
    loop = re.search(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms", out)
    if p.returncode != 0 or not loop:
        err = [ln for ln in out.splitlines() if "ERROR" in ln] or out.splitlines()[-5:]
        return {"procs": procs, "failed": f"rc {p.returncode}: {' | '.join(err)[-800:]}", "command": " ".join(cmd)}
    loop_s = float(loop.group(1))
    atoms_end = int(loop.group(4))
    breakdown = {f"{k.lower()}_s": float(v) for k, v in re.findall(r"^(\w+)\s+time \(%\) = ([0-9.eE+-]+)", out, re.M)}
    builds = re.search(r"Neighbor list builds = (\d+)", out)
    version = re.search(r"LIGGGHTS \(Version ([^)]*)\)", out)
    warnings = sorted({ln.strip() for ln in out.splitlines() if "WARNING" in ln})[:10]
    data = np.loadtxt(force, comments="#", ndmin=2) if force.exists() else np.zeros((0, 4))
    return {
        "procs": procs,
        "command": " ".join(cmd),
        "version": version.group(1) if version else None,
        "loop_time_s": loop_s,
        "process_wall_s": wall,
        "particle_steps_per_s": atoms_end * steps / loop_s,
        "atoms_at_end": atoms_end,
        "neighbor_list_builds": int(builds.group(1)) if builds else None,
        "time_breakdown_s": breakdown,
        "draught_N": draught_stats(data[:, 0], -data[:, 1], steps),
        "warnings": warnings,
    }


def draught_stats(step: np.ndarray, draught: np.ndarray, steps: int) -> dict:
    """Mean and spread of the draught samples in the last half of the pass."""
    late = step > steps / 2
    if not late.any():
        return {"mean": None, "samples": 0}
    d = draught[late]
    return {"mean": float(d.mean()), "std": float(d.std()), "samples": int(late.sum()),
            "mean_whole_pass": float(draught.mean())}


# --- warpdem --------------------------------------------------------------------------------
def pass_model(bed: Bed, tool: Tool, restitution_model: str) -> wd.Model:
    b = soil_builder(restitution_model)
    b.add_particles(bed.q, bed.r, "soil")  # zero velocities, as exported to LIGGGHTS
    b.add_box((0.0, 0.0, 0.0), (bed.lx, bed.ly, 1.0), "steel")
    b.add_mesh(tool.vertices, tool.indices, "steel", position=tuple(tool.position),
               motion=[wd.MotionSegment(0.0, (TOOL_SPEED, 0.0, 0.0))], name="hoe")
    return b.finalize("cpu")


def best(runs: list[dict], key: str) -> dict:
    """The fastest of repeated runs (failed ones only if all failed), with every time listed."""
    ok = [r for r in runs if key in r]
    if not ok:
        return runs[0]
    out = dict(min(ok, key=lambda r: r[key]))
    out[f"{key}_all"] = [r[key] for r in ok]
    return out


def run_warpdem(model: wd.Model, dt: float, steps: int, sample_every: int, warmup: int) -> dict:
    # throw-away warm-up on its own state: compiles every kernel, so the timed pass below
    # starts from exactly the exported bed and tool pose
    if warmup:
        scratch, ws = model.state(), wd.Solver(model)
        advance(ws, scratch, dt, warmup)
        del scratch, ws

    state, solver = model.state(), wd.Solver(model)
    samples: list[tuple[int, float]] = []
    wp.synchronize_device("cpu")
    t0 = time.perf_counter()
    done = 0
    while done < steps:
        k = min(sample_every, steps - done)
        advance(solver, state, dt, k)
        done += k
        if done % sample_every == 0:
            samples.append((done, -float(state.mesh_force(model)[0][0])))
    wp.synchronize_device("cpu")
    wall = time.perf_counter() - t0
    s = np.array(samples).reshape(-1, 2)
    q = state.particle_q.numpy()
    return {
        "wall_s": wall,
        "particle_steps_per_s": model.particle_count * steps / wall,
        "ms_per_step": 1e3 * wall / steps,
        # engine internals may change: report them only where present
        "neighbor_list_builds": getattr(solver, "rebuild_count", None),
        "skin_m": getattr(solver, "skin", None),
        "particles_outside_box": int(np.sum(np.any(~np.isfinite(q), 1) | (q[:, 2] < -0.01))),
        "draught_N": draught_stats(s[:, 0], s[:, 1], steps),
    }


# --- main -----------------------------------------------------------------------------------
def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--particles", type=int, default=20000)
    ap.add_argument("--steps", type=int, default=3000, help="steps of the timed tool pass")
    ap.add_argument("--radius", type=float, default=0.0025, help="mean radius (m); +-20 %% uniform")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--settle-steps", type=int, default=10000, help="most settle steps")
    ap.add_argument("--sample-every", type=int, default=10, help="draught sample interval (steps)")
    ap.add_argument("--warmup", type=int, default=20, help="warpdem compile warm-up steps (untimed)")
    ap.add_argument("--restitution-model", default="edem", choices=["edem", "exact"])
    ap.add_argument("--repeats", type=int, default=3, help="timed passes per code; the fastest is reported")
    ap.add_argument("--mpi", type=int, default=1, help="also run LIGGGHTS on this many MPI processes")
    ap.add_argument("--cache-dir", type=Path, default=Path.home() / ".cache" / "warpdem")
    ap.add_argument("--workdir", type=Path, default=REPO / "out" / "bench_liggghts",
                    help="where the LIGGGHTS inputs and logs go")
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "cpu_liggghts.json")
    args = ap.parse_args(argv)
    wp.config.quiet = True
    wp.init()

    bed = settle_bed(args.particles, args.radius, args.seed, args.settle_steps, args.restitution_model,
                     args.cache_dir)
    tool = make_tool(bed)
    model = pass_model(bed, tool, args.restitution_model)
    dt = 0.3 * model.rayleigh_time_step
    skin = wd.Solver(model).skin
    travel = TOOL_SPEED * dt * args.steps
    notes = []
    if travel > bed.lx - 0.05:
        notes.append(f"the tool travels {travel:.3f} m, close to or past the box length {bed.lx:.3f} m")

    work = args.workdir / f"n{args.particles}_s{args.steps}"
    write_liggghts_inputs(work, bed, tool, dt, skin, args.steps, args.sample_every,
                          thermo_every=max(args.steps // 5, 1))
    exe, install_note = ensure_liggghts()
    if install_note:
        notes.append(install_note)
    # the two codes alternate, best of --repeats each, so that load from other processes on
    # the machine hits both alike
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    lig_runs: list[dict] = []
    wd_runs: list[dict] = []
    for rep in range(args.repeats):
        if exe:
            lig_runs.append(run_liggghts(exe, work, 1, args.steps))
        print(f"warpdem pass {rep + 1}/{args.repeats}: {args.steps} steps ...", file=sys.stderr)
        wd_runs.append(run_warpdem(model, dt, args.steps, args.sample_every, args.warmup if rep == 0 else 0))
    wdm = best(wd_runs, "wall_s")
    wdm["compile_warmup_steps"] = args.warmup  # untimed, on a throw-away state, before the first pass
    lig = [best(lig_runs, "loop_time_s")] if lig_runs else []
    if exe and args.mpi > 1:
        lig.append(best([run_liggghts(exe, work, args.mpi, args.steps) for _ in range(args.repeats)], "loop_time_s"))

    one = next((r for r in lig if r["procs"] == 1 and "loop_time_s" in r), None)
    ratio = wdm["particle_steps_per_s"] / one["particle_steps_per_s"] if one else None
    dw = wdm["draught_N"]["mean"]
    dl = one["draught_N"]["mean"] if one else None
    doc = {
        "benchmark": "hoe_pass_vs_liggghts",
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "command": " ".join([Path(sys.executable).name] + sys.argv),
        "host": platform.node(),
        "cpu": cpu_name(),
        "cpu_count": os.cpu_count(),
        "load_average_1min_at_start": load,
        "repeats": args.repeats,
        "versions": {"python": platform.python_version(), "warp": wp.__version__, "warpdem": wd.__version__,
                     "liggghts": one["version"] if one else None},
        "particles": args.particles,
        "steps": args.steps,
        "dt_s": dt,
        "dt_over_rayleigh": 0.3,
        "rayleigh_time_step_s": model.rayleigh_time_step,
        "skin_m": skin,
        "restitution_model_warpdem": args.restitution_model,
        "bed": {"box_m": [bed.lx, bed.ly], "surface_z_m": bed.surface_z, "settle_steps": bed.settle_steps,
                "settle_max_speed_m_per_s": bed.settle_max_speed, "from_cache": bed.cached},
        "tool": {"opener": "hoe", "width_m": tool.opener.width, "thickness_m": tool.opener.thickness,
                 "rake_angle_deg": tool.opener.rake_angle_deg, "height_m": tool.opener.height,
                 "depth_m": tool.depth, "start_tip_m": tool.position.tolist(), "speed_m_per_s": TOOL_SPEED,
                 "travel_m": travel, "triangles": len(tool.indices) // 3},
        "warpdem_cpu": wdm,
        "liggghts": lig,
        "particle_steps_per_s": {"warpdem": wdm["particle_steps_per_s"],
                                 "liggghts_1proc": one["particle_steps_per_s"] if one else None,
                                 **{f"liggghts_{r['procs']}proc": r["particle_steps_per_s"]
                                    for r in lig if r["procs"] > 1 and "particle_steps_per_s" in r}},
        "ratio_warpdem_over_liggghts": ratio,
        "draught_last_half_N": {"warpdem": dw, "liggghts": dl,
                                "ratio_warpdem_over_liggghts": dw / dl if (dw is not None and dl) else None},
        "liggghts_workdir": str(work),
        "notes": notes,
    }
    text = json.dumps(doc, indent=2)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    print(f"\nparticle-steps/s: warpdem {wdm['particle_steps_per_s']:.3g}, LIGGGHTS (1 proc) "
          f"{one['particle_steps_per_s'] if one else float('nan'):.3g}, ratio {ratio if ratio else float('nan'):.3g}; "
          f"draught warpdem {dw if dw is not None else float('nan'):.3g} N, LIGGGHTS "
          f"{dl if dl is not None else float('nan'):.3g} N", file=sys.stderr)
    return 0 if one else 1


if __name__ == "__main__":
    sys.exit(main())
