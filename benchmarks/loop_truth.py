#!/usr/bin/env python
"""What the truth itself scores on the loop's yardstick: the hidden model of a kept
``bench_loop.py`` run at the loop's seeds, its error per split and metric; JSON out.

``bench_loop.py --keep DIR`` leaves the data (``DIR/data/measured.csv``, made with the hidden
overrides) and the loop's report (``DIR/loop/loop.json``). This runs every condition of the data
with the hidden overrides (``--hidden``, as given to ``bench_loop.py``) at the seeds the loop's
baseline and its runs after ran (the scene's own and its noise seeds) and gives the RMS
residual/σ and the mean relative error of their mean, on the training and the held-out rows, in
the σ of the loop's calibration -- beside the report's before and after. Where the truth itself
leaves much more than 1, the data's own scatter (one bed a condition) bounds what any calibration
can reach there.

    python benchmarks/loop_truth.py DIR --hidden interactions.2.static_friction=0.75
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np
import warp as wp
from common import emit, run_header

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "loop"))

from undeclared import run_options  # noqa: E402

from warpdem.loop.calibrate import error_summary  # noqa: E402
from warpdem.run import check_device  # noqa: E402
from warpdem.validation import load_measured, validate  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("keep", type=Path, help="the folder of bench_loop.py --keep")
    ap.add_argument("--hidden", nargs="*", default=["interactions.2.static_friction=0.75"],
                    help="the overrides the data were made with (default bench_loop.py's)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--worlds", type=int, default=25)
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args()
    device = check_device(args.device)
    wp.config.quiet = True
    report = json.loads((args.keep / "loop" / "loop.json").read_text())
    cal = report["calibration"]
    if cal is None:
        raise SystemExit(f"{args.keep}: the loop calibrated nothing; no yardstick to score the truth on")
    source = args.keep / "data" / "measured.csv"
    table = list(csv.reader(source.open()))
    col = table[0].index("overrides")
    truth = source.with_name("truth.csv")  # beside the scene file the data name
    with truth.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(table[0])
        for line in table[1:]:
            line = list(line)
            line[col] = ";".join(o for o in (line[col], *args.hidden) if o)
            w.writerow(line)
    data = load_measured([truth])
    seeds = report["trace"]["seeds"]
    options = dict(run_options(args.keep, device), worlds=args.worlds, plots=False, write_report=False,
                   log=lambda _m: None)
    runs = []  # the scene's own seed (None) and the noise seeds: two validations, one list of seeds each
    for part in ([None] if None in seeds else []), [s for s in seeds if s is not None]:
        if part:
            res = validate(data, report["scene_set"], out_dir=args.keep / "truth",
                           seeds=None if part == [None] else part, **options)
            runs.append([rr.per_seed for rr in res.rows])
    per_seed = [sum((list(p[i]) for p in runs), []) for i in range(len(data.rows))]
    rows = cal["rows"]  # the fitted rows, in the data's order
    index = sorted((*cal["train_rows"], *cal["test_rows"]))
    measured, sigma = np.full(len(data.rows), np.nan), np.full(len(data.rows), np.nan)
    measured[index] = [r["measured"] for r in rows]
    sigma[index] = [r["sigma"] for r in rows]
    simulated = np.array([np.mean(v) if v and None not in v else np.nan for v in per_seed], dtype=float)
    residual = simulated - measured
    metrics = [rr.metric for rr in data.rows]
    doc = {**run_header(), "device": str(wp.get_device(device)), "keep": str(args.keep), "hidden": args.hidden,
           "seeds": seeds, "calibrated": {"candidate": cal["candidate"], "values": cal["values"], "std": cal["std"]},
           "held_out": {"before": cal["held_out"]["before"], "after": cal["held_out"]["after"],
                        "truth": error_summary(cal["test_rows"], residual, sigma, measured, metrics)},
           "training": {"before": cal["training"]["before"], "after": cal["training"]["after"],
                        "truth": error_summary(cal["train_rows"], residual, sigma, measured, metrics)},
           "rows": [{"label": r["label"], "split": r["split"], "measured": float(m), "truth": float(t),
                     "truth_seed_std": float(np.std(v, ddof=1)) if len(v) > 1 and None not in v else None,
                     "sigma": float(s), "residual_after": r["residual_after"]}
                    for r, m, t, v, s in zip(rows, measured[index], simulated[index], [per_seed[i] for i in index],
                                             sigma[index])]}
    emit(doc, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
