#!/usr/bin/env python
"""Sphere insertion: random sequential insertion (``soil_bin.insert_spheres``) against the
jittered lattice (``insertion.insert_spheres_on_lattice``); JSON out.

The column is the demo bed's (``scenes/demo_hoe.toml``: diameters uniform in 5-6 mm, a plan of
length:width 0.35:0.12) widened to hold N particles: a 0.04 m deposit at the settled solids
fraction ``settle.packing_estimate`` inserted in a column at ``settle.insertion_packing``, as
``SoilBin._fill`` sizes it, above a settled-like bed of obstacles (a top-up round) whose tops
reach up to a diameter above the column's floor. Reports seconds per million particles of each
and their ratio; the old insertion is skipped for N above ``--old-max``.

``--settle-demo`` also builds the demo bed (settled on the CPU, each in its own cache folder)
with each insertion -- by replacing the insertion function ``SoilBin._fill`` calls within this
script -- and reports the settled bulk density per layer, settle steps and wall times per seed,
so the packing of the two can be compared within the seed-to-seed spread. Each insertion's beds
take their own scene overrides (``--old-set``, ``--new-set``); by default each at the
``settle.insertion_packing`` it is compared at: 0.3 for the old one (whose column grows while
candidates are rejected, to an effective fraction near 0.2 in these beds: ``old_column_top_m``),
0.2 for the lattice (which fills its column at exactly that fraction).

    python benchmarks/bench_insertion.py --particles 10000 100000 1000000 --out insertion_cpu.json
    python benchmarks/bench_insertion.py --particles 10000 --settle-demo --seeds 0 1
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import tempfile
import time

import numpy as np
from common import emit, run_header

from warpdem.scenes import soil_bin
from warpdem.scenes.insertion import insert_spheres_on_lattice

OLD = soil_bin.insert_spheres  # random sequential insertion
OLD_SET = ["settle.insertion_packing=0.3"]
NEW_SET = ["settle.insertion_packing=0.2"]
D_MIN, D_MAX = 0.005, 0.006  # m, the demo's diameters
ASPECT = 0.35 / 0.12  # the demo bin's length / width
DEPTH = 0.04  # m, the demo bed's depth


def column(n: int, seed: int) -> dict:
    """Radii (m), box and obstacles of one insertion of ``n`` demo particles (see the module docs)."""
    s = soil_bin.SettleSettings()
    rng = np.random.default_rng(seed)
    d = rng.uniform(D_MIN, D_MAX, n)
    mean_cube = (D_MAX ** 4 - D_MIN ** 4) / (4.0 * (D_MAX - D_MIN))
    area = n * math.pi / 6.0 * mean_cube / (s.packing_estimate * DEPTH)
    width = math.sqrt(area / ASPECT)
    length = ASPECT * width
    height = max(n * math.pi / 6.0 * mean_cube / (s.insertion_packing * area), 2.0 * D_MAX)
    # obstacles: the top of a settled bed, one layer of spheres whose tops reach from the column's
    # floor z0 = 0 up to a diameter above it (z0 is a median fill level)
    m = max(1, int(0.8 * area / D_MAX ** 2))
    od = rng.uniform(D_MIN, D_MAX, m)
    oq = insert_spheres_on_lattice(0.5 * od, (0.0, 0.0, -D_MAX), (length, width, D_MAX), rng, grow_z=False)
    return {"radii": 0.5 * d, "lower": (0.0, 0.0, 0.0), "upper": (length, width, height),
            "obstacles": (oq, 0.5 * od), "plan_m": [length, width], "column_m": height, "obstacle_count": m}


def time_insertion(fn, c: dict, seed: int, repeats: int = 1) -> tuple[float, np.ndarray]:
    """Best wall time (s) of ``repeats`` insertions of the column ``c``, and its centres (m)."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        q = fn(c["radii"], c["lower"], c["upper"], np.random.default_rng(seed), obstacles=c["obstacles"])
        best = min(best, time.perf_counter() - t0)
    return best, q


def speed(particles: list[int], old_max: int, seed: int, repeats: int) -> list[dict]:
    rows = []
    for n in particles:
        c = column(n, seed)
        row = {"particles": n, "plan_m": c["plan_m"], "column_m": c["column_m"], "obstacles": c["obstacle_count"]}
        for name, fn in (("old", OLD), ("new", insert_spheres_on_lattice)):
            if name == "old" and n > old_max:
                row["old_s"] = row["old_s_per_million"] = None
                continue
            wall, q = time_insertion(fn, c, seed, 1 if name == "old" else repeats)
            row[f"{name}_s"] = wall
            row[f"{name}_s_per_million"] = wall / n * 1e6
            row[f"{name}_column_top_m"] = float(q[:, 2].max() + c["radii"].max())
        row["ratio_old_to_new"] = (row["old_s"] / row["new_s"]) if row["old_s"] is not None else None
        rows.append(row)
    return rows


def settle_demo(seeds: list[int], preset: str | None, overrides: dict[str, list[str]]) -> dict:
    """The demo bed settled on the CPU with each insertion of ``overrides`` (its scene overrides,
    ``"dotted.key=value"``), per seed."""
    from warpdem.scenes import DEFAULT_SCENE, load_scene

    # SoilBin._fill calls the insertion by one of these names (the old one, or the lattice once
    # the factory uses it); replacing whichever the module holds selects the variant
    names = [name for name in ("insert_spheres", "insert_spheres_on_lattice") if hasattr(soil_bin, name)]
    originals = {name: getattr(soil_bin, name) for name in names}
    runs = []
    for variant, fn in (("old", OLD), ("new", insert_spheres_on_lattice)):
        if variant not in overrides:
            continue
        for seed in seeds:
            exp = load_scene(DEFAULT_SCENE, [f"seed={seed}"] + ([f'preset="{preset}"'] if preset else [])
                             + overrides[variant])
            for name in names:
                setattr(soil_bin, name, fn)
            try:
                with tempfile.TemporaryDirectory() as cache:
                    t0 = time.perf_counter()
                    exp.prepare(device="cpu", cache_dir=cache)
                    wall = time.perf_counter() - t0
            finally:
                for name, f in originals.items():
                    setattr(soil_bin, name, f)
            bed = exp.bed
            rounds = [r for dep in bed.info["deposits"] for r in dep["rounds"]]
            runs.append({
                "variant": variant, "seed": seed, "overrides": overrides[variant], "particles": bed.count,
                "settle_steps": bed.info["steps"],
                "fill_wall_s": bed.info["wall_time_s"], "prepare_wall_s": wall,
                "insert_wall_s": sum(r["insert_wall_s"] for r in rounds), "rounds": len(rounds),
                "inserted": sum(r["inserted"] for r in rounds),
                "column_top_m": [r["column_top_m"] for r in rounds],
                "fill_level_m": [r["fill_level_m"] for r in rounds],
                "trimmed": [r["trimmed"] for r in rounds], "converged": bed.info["converged"],
                "layers": [dataclasses.asdict(lr) for lr in bed.report],
            })
            print(f"# {variant} seed {seed}: {bed.count} particles, {bed.info['steps']} steps, "
                  + ", ".join(f"{lr.name} {lr.bulk_density_kg_per_m3:.1f} kg/m^3" for lr in bed.report), flush=True)
    summary = {}
    for variant in overrides:
        mine = [r for r in runs if r["variant"] == variant]
        dens = np.array([[lr["bulk_density_kg_per_m3"] for lr in r["layers"]] for r in mine])
        summary[variant] = {
            "layers": [lr["name"] for lr in mine[0]["layers"]],
            "bulk_density_mean_kg_per_m3": dens.mean(axis=0).tolist(),
            "bulk_density_seed_spread_kg_per_m3": (dens.max(axis=0) - dens.min(axis=0)).tolist(),
            "settle_steps_mean": float(np.mean([r["settle_steps"] for r in mine])),
            "fill_wall_s_mean": float(np.mean([r["fill_wall_s"] for r in mine])),
            "insert_wall_s_mean": float(np.mean([r["insert_wall_s"] for r in mine])),
        }
    if {"old", "new"} <= summary.keys():
        old, new = summary["old"], summary["new"]
        diff = np.subtract(new["bulk_density_mean_kg_per_m3"], old["bulk_density_mean_kg_per_m3"])
        spread = np.maximum(new["bulk_density_seed_spread_kg_per_m3"], old["bulk_density_seed_spread_kg_per_m3"])
        summary["new_minus_old_kg_per_m3"] = diff.tolist()
        summary["new_not_lower_within_spread"] = bool(np.all(diff >= -spread))
    return {"scene": DEFAULT_SCENE, "preset": preset, "device": "cpu", "seeds": seeds, "overrides": overrides,
            "runs": runs, "summary": summary}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--particles", type=int, nargs="+", default=[10_000, 100_000])
    ap.add_argument("--old-max", type=int, default=100_000, help="largest N the old insertion is timed at")
    ap.add_argument("--seed", type=int, default=0, help="seed of the insertion columns")
    ap.add_argument("--settle-demo", action="store_true", help="also settle the demo bed with each insertion")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="scene seeds of --settle-demo")
    ap.add_argument("--repeats", type=int, default=3, help="the new insertion's time is the best of this many")
    ap.add_argument("--variants", nargs="+", default=["old", "new"], choices=["old", "new"],
                    help="insertions --settle-demo builds the bed with")
    ap.add_argument("--old-set", action="append", metavar="KEY=VALUE",
                    help=f"scene override of the old insertion's beds (repeatable; default {OLD_SET[0]})")
    ap.add_argument("--new-set", action="append", metavar="KEY=VALUE",
                    help=f"scene override of the new insertion's beds (repeatable; default {NEW_SET[0]})")
    ap.add_argument("--preset", default=None, help="scene preset of --settle-demo (the demo uses none)")
    ap.add_argument("--out", help="write the JSON here as well as to stdout")
    args = ap.parse_args()
    doc = run_header()
    doc["insertion"] = {"old": "warpdem.scenes.soil_bin.insert_spheres",
                        "new": "warpdem.scenes.insertion.insert_spheres_on_lattice",
                        "diameters_m": [D_MIN, D_MAX],
                        "rows": speed(args.particles, args.old_max, args.seed, args.repeats)}
    if args.settle_demo:
        sets = {"old": args.old_set or OLD_SET, "new": args.new_set or NEW_SET}
        doc["settle_demo"] = settle_demo(args.seeds, args.preset, {v: sets[v] for v in args.variants})
    emit(doc, args.out)


if __name__ == "__main__":
    main()
