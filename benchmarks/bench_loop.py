#!/usr/bin/env python
"""Wall time of the whole loop on measured data of ten conditions of the tests' bin; JSON out.

The data are made as the undeclared-effect tests make them (``tests/loop/undeclared.py``): the
817-particle bin of ``tests/loop/tiny_bin.toml`` run with a hidden effect (``--hidden``,
default a soil-tool friction of 0.75 where the scene has 0.3) at the conditions of
``--rakes`` x ``--depths`` (default 30-90 deg by 15 at 7 and 13 mm: ten), 3 % noise, a particle
seed the loop does not run. Then ``close_loop`` runs on them from nothing (fresh folders: every
baseline, signature, pair and calibration run is made) with the undeclared-effect tests'
options (one stage, four design points a parameter) and ``--worlds`` runs of each validation
packed as worlds of one model. Reported: the seconds of making the data and of the loop, the
runs made and how many of them as worlds, the solver's share, the verdict, the calibrated
values with their uncertainty, and the held-out error before and after.

    python benchmarks/bench_loop.py --device cpu --worlds 20
    python benchmarks/bench_loop.py --device cpu --worlds 20 --bed-scatter --keep DIR

With ``--keep DIR`` a second call reuses every run the first made (its loop time is then that
of reading them and of the runs the options add).
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import warp as wp
from common import emit, run_header

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "loop"))

from undeclared import make_data, run_options  # noqa: E402

from warpdem.io.run_folder import json_ready  # noqa: E402
from warpdem.loop.loop import close_loop  # noqa: E402
from warpdem.run import check_device  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--hidden", nargs="*", default=["interactions.2.static_friction=0.75"],
                    help="the overrides of the hidden effect (default a soil-tool friction of 0.75)")
    ap.add_argument("--rakes", nargs="+", type=float, default=[30.0, 45.0, 60.0, 75.0, 90.0])
    ap.add_argument("--depths", nargs="+", type=float, default=[0.007, 0.013])
    ap.add_argument("--worlds", type=int, default=20)
    ap.add_argument("--bed-scatter", action="store_true",
                    help="the loop's bed_scatter: a row measured once counts its one bed's scatter throughout")
    ap.add_argument("--keep", type=Path, help="keep the runs in this folder (default: a temporary one)")
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args()
    device = check_device(args.device)
    wp.config.quiet = True
    root = args.keep or Path(tempfile.mkdtemp(prefix="bench_loop_"))
    conditions = tuple(f"opener.shape.rake_angle_deg={a!r};opener.depth_m={d!r}" for d in args.depths
                       for a in args.rakes)
    options = run_options(root, device)

    def quiet(_msg: str) -> None:
        pass

    t0 = time.perf_counter()
    data = make_data(root / "data", args.hidden, name="measured.csv", conditions=conditions, **options)
    t1 = time.perf_counter()
    res = close_loop(data, scene_set="paper", out_dir=root / "loop", design_points=4, stages=1,
                     worlds=args.worlds, bed_scatter=args.bed_scatter, log=quiet, **options)
    t2 = time.perf_counter()
    records = [json.loads(p.read_text()) for p in (root / "loop" / "runs").glob("*/run.json")]
    records = [r for r in records if r.get("status") == "complete"]
    cal = res.calibration
    doc = {**run_header(), "device": str(wp.get_device(device)), "hidden": args.hidden, "conditions": list(conditions),
           "worlds": args.worlds, "bed_scatter": args.bed_scatter, "data_s": t1 - t0, "loop_s": t2 - t1,
           "runs": len(records),
           "runs_as_worlds": sum("worlds" in r for r in records),
           "solver_s": sum((r.get("timings_s") or {}).get("pass") or 0.0 for r in records),
           "verdict": res.trace.verdict, "ranking": [
               {"candidate": f.candidate, "explained_fraction": f.explained_fraction, "f_pvalue": f.f_pvalue}
               for f in res.trace.ranking[:5]],
           "calibrated": None if cal is None else {k: {"value": v, "std": cal.std[k]} for k, v in cal.values.items()},
           "held_out": None if cal is None else cal.held_out(), "notes": res.notes}
    if args.keep is None:
        shutil.rmtree(root, ignore_errors=True)
    emit(json_ready(doc), args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
