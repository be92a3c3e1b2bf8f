"""A stand-in simulation over the working depth for the loop's statistical tests: twelve rows
(draught and vertical force at six depths), each run the truth plus seed noise drawn apart per
(realisation, setting, seed), as a run that settles its own bed draws it, and measured data the
truth plus the measurement's noise."""
from __future__ import annotations

import csv
import zlib
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

from warpdem.validation import COLUMNS
from warpdem.validation.validate import RowResult, ValidationResult

SCENE = Path(__file__).with_name("tiny_bin.toml")
DEPTHS = (0.006, 0.008, 0.010, 0.012, 0.014, 0.016)
"""The conditions' working depths (m), two metrics each: twelve fitted rows."""

Truth = Callable[[Mapping[str, str]], Mapping[str, float]]
"""A setting's scene keys (dotted key -> value, as its overrides write them) -> each metric (N)."""


def stand_in(truth: Truth, seed_noise: float, salt: int) -> Callable[..., ValidationResult]:
    """A validate whose runs are ``truth`` plus Gaussian seed noise of ``seed_noise`` (N)."""
    def validate(data, scene_set="cpu", device="cpu", out_dir="out", seeds=None, **kw):
        seed_list = [None] if not seeds else list(seeds)
        rows = []
        for r in data.rows:
            values = dict(o.split("=", 1) for o in r.overrides)
            per = []
            for s in seed_list:
                rng = np.random.default_rng(zlib.crc32(repr((salt, sorted(r.overrides), r.metric, s)).encode()))
                per.append(truth(values)[r.metric] + rng.normal(scale=seed_noise))
            rows.append(RowResult(row=r, simulated=float(np.mean(per)), per_seed=per))
        return ValidationResult(rows=rows, runs=[], scene_set=scene_set, device=device, out_dir=Path(out_dir),
                                seeds=seed_list)
    return validate


def write_data(folder: Path, truth: Truth, measurement: float, salt: int,
               hidden: Mapping[str, str] | None = None) -> Path:
    """Measured rows at every depth: ``truth`` of the scene with ``hidden`` (scene keys the
    model lacks) plus the measurement's Gaussian noise, ``measurement`` (N) stated as the
    uncertainty; returns the CSV's path."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / SCENE.name).write_text(SCENE.read_text())
    rng = np.random.default_rng(10_000 + salt)
    rows = [COLUMNS]
    for d in DEPTHS:
        for m, v in truth({"opener.depth_m": repr(d), **(hidden or {})}).items():
            rows.append(["synthetic", "", "", SCENE.name, f"opener.depth_m={d!r}", m, "value",
                         repr(v + rng.normal(scale=measurement)), "N", repr(measurement), "", "", ""])
    with (folder / "measured.csv").open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    return folder / "measured.csv"
