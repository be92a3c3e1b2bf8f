#!/usr/bin/env python
"""Where a step's time goes: GPU time per kernel, registers and local memory per kernel, and the
contact-list statistics, for the soil bin with a moving hoe of ``bench_soil_bin.py``; JSON out.

The same settled bed and tool as ``bench_soil_bin.py`` (same cache). After ``--warmup`` steps,
``--steps`` steps run with plain launches (no CUDA graph, so that every kernel is recorded
separately) inside ``wp.timing_begin`` (CUDA activity timing); the kernels are aggregated by
name into ms per step. Then the same number of steps runs with ``Solver.advance`` (graphs) for
the undisturbed speed. On the CPU only the list statistics and the graph-free speed are given.

    python benchmarks/profile_step.py --device cuda:0 --particles 1000000 --out profile_1m.json
    python benchmarks/profile_step.py --device cpu --particles 5000 --steps 50 --settle-steps 300
"""
from __future__ import annotations

import argparse
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_settle import LAWS  # noqa: E402
from bench_soil_bin import (  # noqa: E402
    LEAD_IN,
    PAIRS,
    add_bed_arguments,
    arrival_warmup,
    bed_from_arguments,
    bench_device,
    bin_model,
    log,
    time_step,
)
from common import contact_list, device_bytes, emit, list_entries, list_slots, run_header  # noqa: E402

import warpdem as wd  # noqa: E402


def list_statistics(model, state) -> dict:
    """Listed and touching partners per particle (mean, max) of the current contact list. A
    particle pair touches when either of its entries says so: with pairs evaluated once only
    the lower index's entry carries the contact bit."""
    n = model.particle_count
    i, partner, active, _history = list_entries(state)
    listed = np.bincount(i, minlength=n)
    pair = active & (partner < n)
    a, b = i[pair].astype(np.int64), partner[pair].astype(np.int64)
    pairs = np.unique(np.minimum(a, b) * n + np.maximum(a, b))
    touching = (np.bincount(pairs // n, minlength=n) + np.bincount(pairs % n, minlength=n)
                + np.bincount(i[active & ~(partner < n)], minlength=n))
    mesh_entry = partner >= n + model.plane_count
    # a warp of the pair kernel loops as long as its longest row: its 32 rows' mean over their maximum
    warps = listed[: n // 32 * 32].reshape(-1, 32)
    # the entries whose law the pair kernel runs (the active bits of the last step): a warp runs
    # the law as often as its busiest lane has such entries (scanning on to each lane's next), or,
    # visiting entry position k by k, once for every position at which some lane has one
    law = active & ~mesh_entry
    position = np.arange(len(i)) - np.repeat(np.cumsum(listed) - listed, listed)
    warp_of = i // 32
    law_lanes = np.bincount(i[law], minlength=n)[: n // 32 * 32].reshape(-1, 32)
    keep = law & (warp_of < n // 32)
    by_position = np.unique(warp_of[keep].astype(np.int64) * (int(position.max(initial=0)) + 1) + position[keep])
    out = {"slots_per_particle": list_slots(state) / n, "listed_mean": float(listed.mean()),
           "listed_max": int(listed.max()),
           "listed_warp_efficiency": float(warps.mean(1).sum() / max(warps.max(1).sum(), 1)),
           "active_mean": float(touching.mean()), "active_max": int(touching.max()),
           "law_warp_efficiency": float(law_lanes.mean(1).sum() / max(law_lanes.max(1).sum(), 1)),
           "law_warp_efficiency_by_position": float(law_lanes.mean(1).sum() / max(len(by_position), 1)),
           "mesh_entries": int(mesh_entry.sum()), "mesh_contacts": int((mesh_entry & active).sum())}
    if hasattr(contact_list(state), "mesh_candidate_count"):
        out["mesh_candidates"] = int(contact_list(state).mesh_candidate_count.numpy()[0])
    return out


def kernel_properties(kernels: dict, device) -> dict:
    out = {}
    for name, kernel in kernels.items():
        try:
            out[name] = wp.get_cuda_kernel_properties(kernel, device)
        except Exception as exc:  # noqa: BLE001 -- a missing property must not lose the profile
            out[name] = {"error": f"{type(exc).__name__}: {exc}"}
    return out


def solver_kernels(solver) -> dict:
    """The kernels a step of this solver may launch, by key."""
    from warpdem.kernels import broadphase, contact, grid, integration

    found = {"contact": solver._contact_kernel}
    mesh_kernel = getattr(solver, "_mesh_contact_kernel", None)  # absent in engines before the split
    if isinstance(mesh_kernel, wp.Kernel):
        found["mesh_contact"] = mesh_kernel
    for mod in (broadphase, contact, grid, integration):
        for v in vars(mod).values():
            if isinstance(v, wp.Kernel) and not v.is_generic:
                found[v.key] = v
    return found


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bed_arguments(ap, particles=1_000_000, device=None)
    ap.add_argument("--law", default="hertz_mindlin", choices=sorted(LAWS))
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--warmup", type=int, default=None,
                    help="untimed steps first (default: until the tool reaches the bin, + 50)")
    ap.add_argument("--lead-in", type=float, default=LEAD_IN,
                    help="how far before the bin's start wall the tool starts (m; default 0.1): the bed, "
                         "restarted without its contact history, comes back to rest before the tool arrives")
    ap.add_argument("--skin", type=float, default=None)
    ap.add_argument("--full-rebuilds", action="store_true",
                    help="rebuild every list each time (Solver(local_rebuild=False))")
    ap.add_argument("--pairs", choices=["gather", "once"], default=None,
                    help="gather: every pair twice, no atomics; once: each pair once, the partner's force by "
                         "atomics (Solver(gather_pairs=...)); default the engine's (once)")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    wp.config.quiet = True
    wp.init()
    device = wp.get_device(bench_device(args.device))

    n = args.particles
    bed = bed_from_arguments(args)
    model, tool = bin_model(bed, args.law, str(device), numpy_mesh=True, lead_in=args.lead_in)
    state = model.state()
    options = {"local_rebuild": not args.full_rebuilds, "gather_pairs": PAIRS[args.pairs]}
    plain = wd.Solver(model, skin=args.skin, use_graph=False, **options)
    dt = time_step(bed, [args.law], args.lead_in, str(device))
    warmup = arrival_warmup(args.lead_in, dt) if args.warmup is None else args.warmup
    plain.advance(state, dt, warmup)
    bonds = 0
    if args.law == "bonded":  # bonds form after the warm-up, as in bench_soil_bin.py
        bonds = plain.form_bonds(state, gap=plain.skin)
        plain.advance(state, dt, wd.Solver.GRAPH_STEPS)
    wp.synchronize_device(device)

    kernels_ms: dict = {}
    r0 = plain.rebuild_count
    m0 = getattr(plain, "mesh_relist_count", 0)  # engines before the mesh relist have none
    f0 = getattr(plain, "full_rebuild_count", r0)  # engines before local rebuilds: all are full
    l0 = getattr(plain, "row_layout_count", 0)  # engines of fixed slots lay out no rows
    s0 = getattr(plain, "row_spill_count", 0)  # nor spill (nor did the rows before spill chunks)
    reference_before = contact_list(state).reference_q.numpy().copy()  # on the CPU numpy() is a view
    if device.is_cuda:
        wp.timing_begin(cuda_filter=wp.TIMING_KERNEL | wp.TIMING_MEMCPY | wp.TIMING_MEMSET)
    t0 = time.perf_counter()
    plain.advance(state, dt, args.steps)
    wp.synchronize_device(device)
    plain_wall = time.perf_counter() - t0
    rebuilds = plain.rebuild_count - r0
    relists = getattr(plain, "mesh_relist_count", 0) - m0
    full = getattr(plain, "full_rebuild_count", plain.rebuild_count) - f0
    layouts = getattr(plain, "row_layout_count", 0) - l0
    spills = getattr(plain, "row_spill_count", 0) - s0
    if device.is_cuda:
        totals: dict = defaultdict(lambda: [0, 0.0])
        for r in wp.timing_end():
            totals[r.name][0] += 1
            totals[r.name][1] += r.elapsed
        kernels_ms = {name: {"calls": c, "ms_per_step": ms / args.steps, "ms_per_call": ms / c}
                      for name, (c, ms) in sorted(totals.items(), key=lambda kv: -kv[1][1])}
    stats = list_statistics(model, state)
    # a particle whose reference moved had its own list rebuilt at least once
    reference_after = contact_list(state).reference_q.numpy()
    stats["rebuilt_fraction"] = float(np.mean(np.any(reference_after != reference_before, axis=1)))

    graphs = wd.Solver(model, skin=args.skin, **options)
    graphs.advance(state, dt, wd.Solver.GRAPH_STEPS * 2)  # capture
    wp.synchronize_device(device)
    graph_l0 = getattr(graphs, "row_layout_count", 0)
    graph_s0 = getattr(graphs, "row_spill_count", 0)
    t0 = time.perf_counter()
    graphs.advance(state, dt, args.steps)
    wp.synchronize_device(device)
    wall = time.perf_counter() - t0
    graph_layouts = getattr(graphs, "row_layout_count", 0) - graph_l0  # each one stops the graphs
    graph_spills = getattr(graphs, "row_spill_count", 0) - graph_s0
    bytes_model, bytes_state, bytes_solver = device_bytes(model, state, graphs)
    layout_ms = None  # one layout of the contact list's rows, alone (engines of fixed slots have none)
    if hasattr(graphs, "_fit_rows") or hasattr(graphs, "search"):
        wp.synchronize_device(device)
        t0 = time.perf_counter()
        for _ in range(5):
            if hasattr(graphs, "search"):
                state.contact_list.lay_out(graphs.search)
            else:  # an engine that kept the list's arrays on the State
                graphs._fit_rows(state)
        wp.synchronize_device(device)
        layout_ms = 1e3 * (time.perf_counter() - t0) / 5

    doc = {
        **run_header(),
        "benchmark": "profile_step",
        "device": str(device),
        "device_name": device.name,
        "particles": n,
        "law": args.law,
        "bonds": bonds,
        "bonds_broken": getattr(state, "bonds_broken", 0),
        "dt_s": dt,
        "steps": args.steps,
        "warmup_steps": warmup,
        "tool": tool,
        "rebuilds_in_profiled_steps": rebuilds,
        "full_rebuilds_in_profiled_steps": full,
        "gather_pairs": not plain._pairs_once,
        "mesh_relists_in_profiled_steps": relists,
        "row_layouts_in_profiled_steps": layouts,
        "row_layouts_in_graph_steps": graph_layouts,
        "row_spills_in_profiled_steps": spills,
        "row_spills_in_graph_steps": graph_spills,
        "row_layout_ms": layout_ms,
        "list": stats,
        "plain_launch_ms_per_step": 1e3 * plain_wall / args.steps,
        "graph_ms_per_step": 1e3 * wall / args.steps,
        "particle_steps_per_s": n * args.steps / wall,
        "device_bytes_per_particle": (bytes_model + bytes_state + bytes_solver) / n,
        "kernel_gpu_ms": kernels_ms,
        "kernel_gpu_ms_per_step_total": sum(v["ms_per_step"] for v in kernels_ms.values()),
        "kernel_properties": kernel_properties(solver_kernels(graphs), device) if device.is_cuda else {},
    }
    log(f"N={n}: {doc['particle_steps_per_s']:.3g} particle-steps/s, {doc['graph_ms_per_step']:.3f} ms/step "
        f"(plain {doc['plain_launch_ms_per_step']:.3f}), {rebuilds} rebuilds ({full} full) and {relists} mesh relists "
        f"in {args.steps} steps, {layouts} + {graph_layouts} row layouts, {spills} + {graph_spills} spills, "
        f"list {stats}")
    emit(doc, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
