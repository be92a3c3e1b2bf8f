#!/usr/bin/env python
"""Runs per hour of a validation packed as worlds of one model against one run at a time; JSON out.

The loop (``warpdem loop``) runs its baseline, each candidate's signature and each calibration
point as one validation each: every measured condition at each seed. Those runs are small
and alike (one scene, one material set), which is what ``validate(..., worlds=N)`` packs into
one model (:func:`warpdem.run.run_worlds`). This times the same validation -- ``--conditions``
of ``--scene`` at ``--seeds`` -- for each of ``--worlds`` (1: one at a time), each into a
fresh folder, through ``warpdem.validation.validate`` as the loop calls it. The beds are
settled (or loaded from ``--cache-dir``) and the kernels compiled before any timing.

Reported per packing: the wall time, seconds per run, the speed-up over one at a time, the
solver's share (the runs' ``timings_s.pass``) and each row's simulated value (packed runs are
the same runs, drifting from one at a time by rounding: ``tests/run/test_worlds.py``).

    python benchmarks/bench_worlds.py --device cpu --worlds 1 6 18
    python benchmarks/bench_worlds.py --device cuda:0 --worlds 1 6 18 36 --seeds 1 2 3 4 5 6
    python benchmarks/bench_worlds.py --device cuda:0 --scene scenes/hoe_rake_sweep_seed003.toml \
        --scene-set cpu --conditions opener.shape.rake_angle_deg=35.0 opener.shape.rake_angle_deg=90.0 \
        --seeds 1 2 3 4 5 --worlds 1 10
"""
from __future__ import annotations

import argparse
import cProfile
import csv
import json
import pstats
import shutil
import sys
import tempfile
import time
from pathlib import Path

import warp as wp
from common import emit, run_header

from warpdem.run import check_device
from warpdem.scenes.calibration import load_any_scene
from warpdem.validation import COLUMNS, load_measured, validate
from warpdem.validation.validate import SCENE_SETS

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "tests" / "loop" / "tiny_bin.toml"
CONDITIONS = [f"opener.shape.rake_angle_deg={a!r};opener.depth_m={d!r}" for d in (0.007, 0.013)
              for a in (30.0, 60.0, 90.0)]
"""The undeclared-effect tests' conditions (tests/loop/undeclared.py)."""


def _data(folder: Path, scene: Path, conditions: list[str]) -> Path:
    """A CSV of one draught row per condition (its value is not what is timed)."""
    shutil.copy(scene, folder / scene.name)
    path = folder / "measured.csv"
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for c in conditions:
            w.writerow(["bench", "", "", scene.name, c, "draught_mean_N", "value", "1.0", "N", "0.03", "", "", ""])
    return path


def _top(profile: cProfile.Profile, n: int) -> list[dict]:
    """The ``n`` functions of most cumulative time (s) of a profile, with their calls and own time."""
    stats = pstats.Stats(profile).stats  # {(file, line, name): (calls, primitive, own, cumulative, callers)}
    rows = sorted(stats.items(), key=lambda kv: -kv[1][3])[:n]
    return [{"function": f"{Path(f).name}:{line}({name})", "calls": c[1], "own_s": c[2], "cumulative_s": c[3]}
            for (f, line, name), c in rows]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--scene", type=Path, default=TINY)
    ap.add_argument("--scene-set", default="paper", choices=sorted(SCENE_SETS),
                    help="the preset the runs take (default paper: the scene file's own values)")
    ap.add_argument("--conditions", nargs="+", default=CONDITIONS, metavar="OVERRIDES",
                    help="';'-separated overrides of each condition (default: the loop tests' six)")
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    ap.add_argument("--worlds", nargs="+", type=int, default=[1, 6, 18])
    ap.add_argument("--no-plots", action="store_true", help="runs without their plots, as the loop makes them")
    ap.add_argument("--profile", type=int, default=0, metavar="N",
                    help="also profile each packing (cProfile): its N functions of most cumulative time")
    ap.add_argument("--cache-dir", type=Path, help="settled beds (default: a temporary folder)")
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args()
    device = check_device(args.device)
    wp.config.quiet = True
    work = Path(tempfile.mkdtemp(prefix="bench_worlds_"))
    cache = args.cache_dir or work / "beds"
    data = load_measured([_data(work, args.scene, args.conditions)])

    def quiet(_msg: str) -> None:
        pass

    t0 = time.perf_counter()
    for s in args.seeds:  # settle (or load) every bed, and compile, before any timing
        preset = [] if SCENE_SETS[args.scene_set] is None else [f"preset={SCENE_SETS[args.scene_set]}"]
        exp = load_any_scene(work / args.scene.name, [*preset, *args.conditions[0].split(";"), f"seed={s}"])
        exp.prepare(device, cache_dir=cache, log=quiet)
    warm = validate(load_measured([_data(work, args.scene, args.conditions[:1])]), args.scene_set, device=device,
                    out_dir=work / "warm", seeds=args.seeds[:1], cache_dir=cache, write_report=False, log=quiet)
    doc = {**run_header(), "device": str(wp.get_device(device)), "scene": str(args.scene), "scene_set": args.scene_set,
           "plots": not args.no_plots,
           "conditions": args.conditions, "seeds": args.seeds, "runs": len(args.conditions) * len(args.seeds),
           "particles_per_run": warm.runs[0].particle_count, "warm_up_s": time.perf_counter() - t0, "packings": []}
    base = None
    for n in args.worlds:
        profile = cProfile.Profile() if args.profile else None
        t = time.perf_counter()
        if profile:
            profile.enable()
        res = validate(data, args.scene_set, device=device, out_dir=work / f"worlds{n}", seeds=args.seeds, worlds=n,
                       cache_dir=cache, write_report=False, plots=not args.no_plots, log=quiet)
        wall = time.perf_counter() - t
        if profile:
            profile.disable()
        passes = [json.loads((r.out_dir / "run.json").read_text())["timings_s"]["pass"] for r in res.runs]
        base = wall if base is None and n == 1 else base
        doc["packings"].append({
            "worlds": n, "wall_s": wall, "seconds_per_run": wall / len(res.runs),
            "runs_per_hour": 3600.0 * len(res.runs) / wall, "solver_s": sum(passes),
            "speedup_over_one_at_a_time": None if base is None else base / wall,
            "statuses": sorted({r.status for r in res.runs}),
            "simulated": [r.simulated for r in res.rows]})
        if profile:
            doc["packings"][-1]["profile"] = _top(profile, args.profile)
    shutil.rmtree(work, ignore_errors=True)
    emit(doc, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
