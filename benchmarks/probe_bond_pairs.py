#!/usr/bin/env python
"""Where the bonds of the soil-bin benchmark's bonded bed lie against its contact list: the
settled bed of ``bench_soil_bin.py`` restarted under the bonded law, bonds formed as the
benchmark forms them (every listed pair within the skin), then ``--steps`` steps; JSON out:
- the bonds, and the share of them whose particles touch (the rest are held apart, up to the
  skin, in tension or at rest);
- for each listed pair in contact that its lister holds a bond of, how many entries of the
  lister's row of bonds a search that starts after the last bond found reads before it finds the
  pair's (1: the rows of bonds keep the contact list's order).

A pair kernel that advanced bonds where it meets their pairs would meet the bonds of pairs in
contact there; the others would need their partner read again, unless the kernel also advanced
bonds at listed pairs apart (docs/benchmarks.md, "Alternatives measured and not used").

    python benchmarks/probe_bond_pairs.py --particles 20000
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_soil_bin import add_bed_arguments  # noqa: E402
from common import contact_list, emit, list_entries, run_header  # noqa: E402
from probe_time_step import bonded_bed  # noqa: E402

from warpdem.contacts import lists_pair  # noqa: E402


def search_reads(rows: dict[int, list[int]], lister: np.ndarray, partner: np.ndarray) -> np.ndarray:
    """Entries read by a search of each lister's row of bond partners (``rows``) for the pair's
    partner, in list order, each search starting after the entry the lister's last one found
    and wrapping around (0 where the row has no such bond)."""
    cursor: dict[int, int] = {}
    reads = np.zeros(len(lister), np.int64)
    for e, (a, b) in enumerate(zip(lister.tolist(), partner.tolist())):
        row = rows.get(a, [])
        k = cursor.get(a, 0)
        for m in range(len(row)):
            k = 0 if k >= len(row) else k
            if row[k] == b:
                reads[e] = m + 1
                cursor[a] = k + 1
                break
            k += 1
    return reads


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bed_arguments(ap)
    ap.add_argument("--steps", type=int, default=50, help="steps after the bonds form, before the count")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    model, state, solver, dt, bonds = bonded_bed(args)
    solver.advance(state, dt, args.steps)
    q, radius = state.particle_q.numpy(), model.particle_radius.numpy()
    held_by, bonded_to, intact, _state = state.bond_list()
    gap = np.linalg.norm(q[held_by] - q[bonded_to], axis=1) - radius[held_by] - radius[bonded_to]
    rows: dict[int, list[int]] = {}
    for a, b in zip(held_by.tolist(), bonded_to.tolist()):
        rows.setdefault(a, []).append(b)
    i, partner, active, _history = list_entries(state)
    n = model.particle_count
    pair = partner < n
    i, partner, active = i[pair], partner[pair], active[pair]
    touching = active | (np.linalg.norm(q[i] - q[partner], axis=1) < radius[i] + radius[partner])
    listed = lists_pair(i, partner) if contact_list(state).half_list else np.ones(len(i), bool)
    keep = touching & listed
    reads = search_reads(rows, i[keep], partner[keep])
    found = reads > 0
    emit({
        **run_header(),
        "benchmark": "probe_bond_pairs",
        "device": args.device,
        "particles": n,
        "dt_s": dt,
        "steps_after_forming": args.steps,
        "bonds": bonds,
        "bonds_intact": int(intact.sum()),
        "bonds_held_per_particle": len(held_by) / n,
        "bond_gap_quantiles_m": dict(zip(("10%", "50%", "90%"), np.quantile(gap, [0.1, 0.5, 0.9]).tolist())),
        "bonds_of_touching_particles": float(np.mean(gap < 0.0)),
        "listed_pairs_in_contact": int(keep.sum()),
        "of_them_bonded": float(found.mean()) if len(found) else 0.0,
        "search_reads_per_bond_found": float(reads[found].mean()) if found.any() else 0.0,
    }, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
