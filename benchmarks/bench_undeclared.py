#!/usr/bin/env python
"""The undeclared-effect table: the loop on every case of the end-to-end tests, the cases in
parallel processes on one device; JSON out.

The cases, their data and the loop's options are those of ``tests/loop/test_undeclared.py``
(``tests/loop/undeclared.py``: ``CASES``, ``OPTIONS``, ``make_data``), in the same folder layout,
so that the folder ``--keep DIR`` then serves the test module as ``WARPDEM_LOOP_E2E_DIR`` and it
runs nothing::

    python benchmarks/bench_undeclared.py --device cuda:0 --worlds 20 --processes 12 --keep out/e2e
    WARPDEM_LOOP_E2E=1 WARPDEM_LOOP_E2E_DIR=out/e2e WARPDEM_LOOP_E2E_DEVICE=cuda:0 \
        pytest tests/loop/test_undeclared.py

How the work is shared out: each case's data in its own process; then the baseline and every
candidate's signature, which depend on the data's conditions only, not on what is hidden (the
control's baseline and first signature, then each other signature in its own process); then the
control's loop on them; then every other case in its own process, in a folder of its own holding hard
links to the control's runs (a run folder is written by one process at a time: its lock), each
case's loop once per ``--bed-scatter`` setting asked for, these sharing the case's runs; last,
every case's runs linked into the shared folder ``DIR/loop``. A run already complete in a folder
is read, not run again, so a call cut short goes on where it stopped.

``--seeds`` names the particle seeds of each measured condition's runs (default the test
module's one); three make each condition three replicates, as a soil bin replicates it, and the
option given again makes another data set of every case, run after the first on the same shared
runs (the loop's own runs do not depend on the data: a later set makes only its hidden runs and
what its loops pick)::

    python benchmarks/bench_undeclared.py --device cuda:0 --seeds 7 8 9 --seeds 10 11 12 --keep out/e2e

Reported per case, seed set and setting: the trace's verdict and first five candidates, what was
switched on, the calibrated values with their uncertainty, the held-out RMS residual/sigma
before and after and their ratio, what noise alone would leave after (and the chi-square p of
the error after against it), the seconds, and the issue's criteria judged as the test module
judges them (``undeclared.judge``: named, recovered, halved; found together; quiet); per case
and setting, how many of the seed sets pass them (``passes``). Each loop's whole record
(``LoopResult.describe``) goes to ``DIR/tables/CASE[-seeds-S]-bed_scatter-on|off.json``.
"""
from __future__ import annotations

import argparse
import multiprocessing
import os
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "loop"))

CONTROL = "control"
"""The case whose loop runs first and alone: nothing hidden, so it calibrates nothing and its
runs are the baseline and the signatures every case shares."""


def _quiet() -> None:
    import warp as wp

    wp.config.quiet = True


def case_data(case: str, root: str, device: str, worlds: int, seeds: tuple[int, ...]) -> float:
    """Make the case's measured CSV (``undeclared.data_csv``) from one run per particle seed of
    ``seeds`` and condition; returns the seconds."""
    from undeclared import make_case_data, run_options

    _quiet()
    t0 = time.perf_counter()
    make_case_data(case, Path(root), seeds, worlds=worlds, **run_options(Path(root), device))
    return time.perf_counter() - t0


def loop_case(case: str, root: str, out_dir: str, device: str, worlds: int, settings: list[bool],
              candidates: list[str] | None, seeds: tuple[int, ...]) -> list[dict]:
    """The loop on the case's data (of the particle ``seeds``) into ``out_dir`` once per
    ``bed_scatter`` setting of ``settings``, one after another (the later reuse the earlier's
    runs); each record to ``DIR/tables``; returns the table's rows."""
    return [_loop_once(case, Path(root), out_dir, device, worlds, s, candidates, seeds) for s in settings]


def _loop_once(case: str, root_p: Path, out_dir: str, device: str, worlds: int, bed_scatter: bool,
               candidates: list[str] | None, seeds: tuple[int, ...]) -> dict:
    from undeclared import CASES, OPTIONS, data_csv, judge, run_options

    from warpdem.io.run_folder import json_ready, write_json
    from warpdem.loop.loop import close_loop

    _quiet()
    t0 = time.perf_counter()
    data = data_csv(root_p, case, seeds)
    res = close_loop(data, candidates, out_dir=out_dir, worlds=worlds,
                     bed_scatter=bed_scatter, write_report=False, **OPTIONS, **run_options(root_p, device))
    seconds = time.perf_counter() - t0
    tables = root_p / "tables"
    tables.mkdir(parents=True, exist_ok=True)
    write_json(tables / f"{data.stem}-bed_scatter-{'on' if bed_scatter else 'off'}.json", res.describe())
    tr, cal = res.trace, res.calibration
    row = {"case": case, "hidden": CASES[case], "seeds": list(seeds), "bed_scatter": bed_scatter, "seconds": seconds,
           "verdict": tr.verdict, "best": None if tr.best is None else tr.best.candidate,
           "indistinct": list(tr.indistinct), "joint": None if tr.joint is None else tr.joint.candidate,
           "ranking": [{"candidate": f.candidate, "explained_fraction": f.explained_fraction,
                        "f_pvalue": f.f_pvalue} for f in tr.ranking[:5]],
           "switched_on": res.switched_on, "notes": res.notes, "judged": judge(case, res)}
    if cal is not None:
        held = cal.held_out()
        row.update(calibrated={k: {"value": v, "std": cal.std[k]} for k, v in cal.values.items()},
                   held_out_before=held["before"]["all"]["rms_normalised"],
                   held_out_after=held["after"]["all"]["rms_normalised"], held_out_ratio=cal.held_out_ratio,
                   held_out_noise_rms=cal.held_out_noise_rms, held_out_after_pvalue=cal.held_out_after_pvalue)
    return json_ready(row)


def signature_runs(case: str, root: str, out_dir: str, device: str, worlds: int, candidate: str,
                   seeds: tuple[int, ...]) -> float:
    """The baseline and the one ``candidate``'s signature of the case's loop, into ``out_dir``
    (``close_loop`` tracing that candidate alone, calibrating nothing); returns the seconds."""
    from undeclared import OPTIONS, data_csv, run_options

    from warpdem.loop.loop import close_loop

    _quiet()
    t0 = time.perf_counter()
    close_loop(data_csv(Path(root), case, seeds), [candidate], out_dir=out_dir, worlds=worlds,
               calibrate_best=False, write_report=False, **OPTIONS, **run_options(Path(root), device))
    return time.perf_counter() - t0


def complete_runs(runs: Path) -> list[Path]:
    """The run folders under ``runs`` that hold a complete run (their metrics written)."""
    return sorted(p.parent for p in runs.glob("*/metrics.json")) if runs.is_dir() else []


def link_runs(src: Path, dst: Path) -> int:
    """Hard-link every complete run folder of ``src`` (a loop's ``runs`` folder) that ``dst``
    lacks into ``dst``; returns how many. A reused run is read, never written, so the two
    folders may share its files."""
    dst.mkdir(parents=True, exist_ok=True)
    n = 0
    for folder in complete_runs(src):
        target = dst / folder.name
        if not target.exists():
            shutil.copytree(folder, target, copy_function=os.link, ignore=shutil.ignore_patterns(".lock"))
            n += 1
    return n


def table(pool: ProcessPoolExecutor, root: Path, device: str, worlds: int, cases: list[str],
          candidates: list[str] | None, settings: list[bool], seeds: tuple[int, ...]) -> dict:
    """Every case's data of the particle ``seeds``, the shared runs and every case's loop, on
    ``pool`` (the module docstring); returns the rows and the seconds of each phase."""
    others = [c for c in cases if c != CONTROL]
    t0 = time.perf_counter()
    data_s: dict[str, float] = {}
    rows: list[dict] = []
    # the first case's data alone: every process after it finds the kernels compiled
    data_s[cases[0]] = pool.submit(case_data, cases[0], str(root), device, worlds, seeds).result()
    futures = {c: pool.submit(case_data, c, str(root), device, worlds, seeds) for c in cases[1:]}
    data_s.update({c: f.result() for c, f in futures.items()})
    t1 = time.perf_counter()
    shared = root / "loop"
    if CONTROL in cases:
        # the baseline and the first signature, then the other signatures side by side, each in
        # a folder of its own holding links to the baseline's runs
        from warpdem.loop.candidates import CANDIDATES

        names = list(candidates or CANDIDATES)
        pool.submit(signature_runs, CONTROL, str(root), str(shared), device, worlds, names[0], seeds).result()
        parts = []
        for name in names[1:]:
            own = root / "signatures" / name
            link_runs(shared / "runs", own / "runs")
            parts.append(pool.submit(signature_runs, CONTROL, str(root), str(own), device, worlds, name, seeds))
        for name, f in zip(names[1:], parts):
            try:
                f.result()
            except Exception as exc:  # the control's loop runs that signature again, and says why it fails
                rows.append({"case": CONTROL, "seeds": list(seeds), "signature": name,
                             "error": f"{type(exc).__name__}: {exc}"})
        for name in names[1:]:
            link_runs(root / "signatures" / name / "runs", shared / "runs")
        rows += pool.submit(loop_case, CONTROL, str(root), str(shared), device, worlds, settings, candidates,
                            seeds).result()
    t2 = time.perf_counter()
    pending = []
    for case in others:  # each case in a folder of its own, holding links to the shared runs
        own = root / "cases" / case
        link_runs(shared / "runs", own / "runs")
        pending.append(pool.submit(loop_case, case, str(root), str(own), device, worlds, settings, candidates, seeds))
    for case, f in zip(others, pending):
        try:
            rows += f.result()
        except Exception as exc:  # one case's failure costs its rows only
            rows.append({"case": case, "seeds": list(seeds), "error": f"{type(exc).__name__}: {exc}"})
    t3 = time.perf_counter()
    linked = sum(link_runs(root / "cases" / c / "runs", shared / "runs") for c in others)
    return {"seeds": list(seeds), "data_s": t1 - t0, "control_s": t2 - t1, "cases_s": t3 - t2,
            "data_s_per_case": data_s, "linked": linked, "rows": rows}


def passes(rows: list[dict]) -> dict[str, dict[str, dict]]:
    """Case -> ``bed_scatter`` setting (``on``/``off``) -> how many of the data sets (seed sets)
    pass the issue's criteria (:func:`undeclared.judge`), of how many, and which."""
    out: dict[str, dict[str, dict]] = {}
    for r in rows:
        if "judged" not in r:
            continue
        cell = out.setdefault(r["case"], {}).setdefault("on" if r["bed_scatter"] else "off",
                                                        {"passes": 0, "of": 0, "passed": [], "failed": []})
        cell["of"] += 1
        cell["passes"] += bool(r["judged"]["passes"])
        cell["passed" if r["judged"]["passes"] else "failed"].append(r["seeds"])
    return out


def main() -> int:
    from common import emit, run_header
    from undeclared import CASE_SCENES, CASES, MEASURED_SEEDS, _scene_beside

    from warpdem.io.run_folder import json_ready
    from warpdem.run import check_device, check_worlds

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--worlds", type=int, default=20, help="runs of a validation packed as worlds of one model")
    ap.add_argument("--processes", type=int, default=os.cpu_count() or 1, help="cases at a time")
    ap.add_argument("--cases", nargs="+", choices=sorted(CASES), default=list(CASES))
    ap.add_argument("--candidates", nargs="+", help="the catalogue's candidates to trace (default all)")
    ap.add_argument("--bed-scatter", choices=("off", "on", "both"), default="both",
                    help="the loop's bed_scatter setting(s) run on each case")
    ap.add_argument("--seeds", nargs="+", type=int, action="append",
                    help="the particle seeds of each measured condition's runs; several make replicates, each row "
                         "their mean and sigma their standard error (default: the test module's one); given again, "
                         "another data set of every case, run after the first")
    ap.add_argument("--keep", type=Path, required=True, help="the folder of the runs (WARPDEM_LOOP_E2E_DIR)")
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args()
    device = check_device(args.device)
    check_worlds(args.worlds)
    if args.processes < 1:
        ap.error(f"--processes = {args.processes}: must be a whole number >= 1")
    seed_sets = [tuple(s) for s in (args.seeds or [MEASURED_SEEDS])]
    for seeds in seed_sets:
        if len(set(seeds)) != len(seeds) or min(seeds) < 0:
            ap.error(f"--seeds {' '.join(map(str, seeds))}: must be distinct whole numbers >= 0")
    if len(set(seed_sets)) != len(seed_sets):
        ap.error("--seeds: a seed set is given twice")
    settings = {"off": [False], "on": [True], "both": [False, True]}[args.bed_scatter]
    root = args.keep.resolve()
    for scene in CASE_SCENES.values():  # written once here, not by processes at once
        _scene_beside(root / "data", scene)
    cases = list(dict.fromkeys([CONTROL, *args.cases])) if CONTROL in args.cases else list(args.cases)
    ctx = multiprocessing.get_context("spawn")  # no process inherits a CUDA context
    sets = []
    with ProcessPoolExecutor(max_workers=args.processes, mp_context=ctx) as pool:
        for seeds in seed_sets:  # one after another: each case's folder has one writer
            sets.append(table(pool, root, device, args.worlds, cases, args.candidates, settings, seeds))
    rows = [r for s in sets for r in s.pop("rows")]
    doc = {**run_header(), "device": device, "worlds": args.worlds, "seeds": [list(s) for s in seed_sets],
           "processes": args.processes, "cases": cases, "bed_scatter": args.bed_scatter, "sets": sets,
           "runs": len(complete_runs(root / "loop" / "runs")), "passes": passes(rows), "rows": rows}
    emit(json_ready(doc), args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
