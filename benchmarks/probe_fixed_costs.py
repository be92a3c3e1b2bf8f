#!/usr/bin/env python
"""Where the fixed per-step costs of the soil-bin step go, on the graphs a study runs; JSON out.

At 100 k particles half of warpdem's step is not the pair kernel: the tool-mesh pass, a dozen small
kernels and the conditional nodes of the captured graphs. The plain-launch profile of
``profile_step.py`` cannot say which of them the graphs wait on (plain launches inflate the small
kernels, and the mesh pass runs on a stream beside the pair kernel). This probe times whole graph
steps of the bin and hoe of ``bench_soil_bin.py`` (same cached bed, same dt and timing window) with
one thing changed at a time (*timing only*: some variants compute a wrong step):

- ``engine``: as shipped;
- ``no_mesh_pass``: the tool-mesh force kernel not launched. The tool then pushes nothing and
  the bed stays at rest, so the lists are rebuilt far less often too: what it saves bounds the
  mesh pass and the rebuilds the tool causes together;
- ``mesh_on_main_stream``: the mesh pass in series with the pair kernel instead of beside it;
- ``row_spare_1``: every layout of the contact rows gives each slice one slot beyond its longest
  row (the engine: none), so that fewer rows overflow at a rebuild and fewer rebuilds list their
  movers twice (after spill chunks);
- ``plus_<k>_nodes``: ``k`` empty one-thread kernels added to each step's physics: the cost of a
  kernel node in the graph;
- ``plus_<k>_conditionals``: ``k`` conditional nodes added to each step, each with one empty
  kernel inside: with ``plus_<k>_nodes``, the cost of a conditional node;
- ``plus_<k>_false_conditionals``: the same with a condition that never holds (the body never
  runs): what a conditional node costs when skipped, as a step's list-update nodes mostly are;
- ``plus_<k>_full_kernels``: ``k`` empty kernels of one thread per particle: the cost of a
  particle-sized launch that does nothing.

Each variant starts from the settled bed, runs the warm-up until the tool has arrived, then
``--steps`` timed steps with ``Solver.advance``; variants alternate over ``--rounds`` rounds.

    python benchmarks/probe_fixed_costs.py --device cuda:0 --particles 100000 --out fixed_100k.json
    python benchmarks/probe_fixed_costs.py --device cpu --particles 3000 --steps 50 --settle-steps 300
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_soil_bin import (  # noqa: E402
    LEAD_IN,
    add_bed_arguments,
    arrival_warmup,
    bed_from_arguments,
    bench_device,
    bin_model,
    log,
    time_step,
)
from common import emit, list_slots, run_header  # noqa: E402

import warpdem as wd  # noqa: E402


@wp.kernel
def nothing(flag: wp.array(dtype=wp.int32)):
    """A kernel that does nothing: it reads a flag that is never negative and writes nothing."""
    if flag[0] < 0:
        flag[0] = 0


class MeshOnMainStream(wd.Solver):
    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._mesh_stream = None


class NoMeshPass(MeshOnMainStream):  # on the main stream: no mesh stream to fork or join
    def _mesh_contact_launch(self, *args) -> None:
        pass


class RowSpare(wd.Solver):
    """Rows laid out with one spare slot per slice."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.search.row_spare = 1


def padded(kind: str, k: int) -> type:
    """A solver whose steps launch ``k`` extra empty kernels (``nodes``, ``full_kernels``) or
    conditional nodes whose condition holds (``conditionals``) or does not (``false_conditionals``)."""

    class Padded(wd.Solver):
        def __init__(self, *args, **kwargs) -> None:
            super().__init__(*args, **kwargs)
            self._never = wp.zeros(1, dtype=wp.int32, device=self.model.device)

        def _physics_launches(self, state, dt: float) -> None:
            super()._physics_launches(state, dt)
            dim = self.model.particle_count if kind == "full_kernels" else 1
            if kind in ("nodes", "full_kernels"):
                for _ in range(k):
                    wp.launch(nothing, dim=dim, device=self.model.device, inputs=[self._running])

        def _step_launches(self, state, dt: float) -> None:
            super()._step_launches(state, dt)
            if kind in ("conditionals", "false_conditionals"):
                dev = self.model.device
                condition = self._running if kind == "conditionals" else self._never
                for _ in range(k):
                    wp.capture_if(condition, on_true=lambda: wp.launch(nothing, dim=1, device=dev,
                                                                       inputs=[self._running]))

    return Padded


def variants(pad: int) -> dict[str, type]:
    return {"engine": wd.Solver, "no_mesh_pass": NoMeshPass, "mesh_on_main_stream": MeshOnMainStream,
            "row_spare_1": RowSpare,
            f"plus_{pad}_nodes": padded("nodes", pad), f"plus_{pad}_conditionals": padded("conditionals", pad),
            f"plus_{pad}_false_conditionals": padded("false_conditionals", pad),
            f"plus_{pad}_full_kernels": padded("full_kernels", pad)}


def warmed_up(bed: dict, solver_class: type, device: str, dt: float, warmup: int) -> tuple:
    """The bin and hoe on ``bed`` with a solver of ``solver_class``, advanced ``warmup`` steps and
    then two graphs' worth more (so that the timed steps' graphs are captured): (model, state, solver)."""
    model, _tool = bin_model(bed, "hertz_mindlin", device, numpy_mesh=True, lead_in=LEAD_IN)
    state = model.state()
    solver = solver_class(model)
    solver.advance(state, dt, warmup)
    solver.advance(state, dt, 2 * wd.Solver.GRAPH_STEPS)
    wp.synchronize_device(model.device)
    return model, state, solver


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bed_arguments(ap, particles=100_000, device=None)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--pad", type=int, default=10, help="extra kernels or conditional nodes per step")
    ap.add_argument("--variants", nargs="+", default=None, help="default: all")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    wp.config.quiet = True
    wp.init()
    device = wp.get_device(bench_device(args.device))

    n = args.particles
    bed = bed_from_arguments(args)
    dt = time_step(bed, ["hertz_mindlin"], LEAD_IN, str(device))
    warmup = arrival_warmup(LEAD_IN, dt)
    chosen = variants(args.pad)
    names = args.variants or list(chosen)
    unknown = sorted(set(names) - set(chosen))
    if unknown:
        raise SystemExit(f"--variants: unknown {unknown}; allowed {sorted(chosen)}")
    runs = []
    for r in range(args.rounds):
        for name in names:
            model, state, solver = warmed_up(bed, chosen[name], str(device), dt, warmup)
            r0, s0 = solver.rebuild_count, solver.row_spill_count
            t0 = time.perf_counter()
            solver.advance(state, dt, args.steps)
            wp.synchronize_device(device)
            wall = time.perf_counter() - t0
            run = {"variant": name, "round": r, "ms_per_step": 1e3 * wall / args.steps,
                   "particle_steps_per_s": n * args.steps / wall, "rebuilds": solver.rebuild_count - r0,
                   "row_spills": solver.row_spill_count - s0, "slots_per_particle": list_slots(state) / n,
                   "tool_force_x_N": float(state.mesh_force(model)[0][0])}
            runs.append(run)
            log(f"{name:>24} round {r}: {run['ms_per_step']:.4f} ms/step, {run['rebuilds']} rebuilds, "
                f"{run['row_spills']} spills")
    best = {name: min(x["ms_per_step"] for x in runs if x["variant"] == name) for name in names}
    base = best.get("engine")
    doc = {**run_header(), "benchmark": "probe_fixed_costs", "device": str(device), "device_name": device.name,
           "particles": n, "dt_s": dt, "warmup_steps": warmup, "steps": args.steps, "pad": args.pad,
           "runs": runs, "best_ms_per_step": best,
           "best_minus_engine_us": {k: 1e3 * (v - base) for k, v in best.items()} if base else {}}
    if base:
        per = {}
        for kind in ("nodes", "conditionals", "false_conditionals", "full_kernels"):
            key = f"plus_{args.pad}_{kind}"
            if key in best:
                per[kind] = 1e3 * (best[key] - base) / args.pad
        doc["us_per_added"] = per
    emit(doc, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
