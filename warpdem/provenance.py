"""Which source made a result: SHA-256 digests of the modules that make a settled bed, a run and
its metrics, so that a cache or a run folder made by other source is not taken for this one's.

A version number is bumped by hand; the source changes whenever the physics or the analysis does.
"""
from __future__ import annotations

import functools
import hashlib
from pathlib import Path

__all__ = ["ANALYSIS_SOURCES", "BED_ENGINE_SOURCES", "RUN_ENGINE_SOURCES", "run_sources", "source_sha256"]

_PACKAGE = Path(__file__).resolve().parent

BED_ENGINE_SOURCES = ("kernels/*.py", "solver.py", "contacts.py", "builder.py", "model.py", "materials.py",
                      "shapes.py", "grid.py", "runner/loop.py", "runner/observers.py",
                      "scenes/soil_bin.py", "scenes/insertion.py")
"""The modules (glob patterns under the ``warpdem`` package) whose source makes a settled bed."""

RUN_ENGINE_SOURCES = (*BED_ENGINE_SOURCES, "scenes/*.py", "runner/*.py", "run.py", "io/checkpoint.py", "params.py")
"""The modules whose source makes a run's particles and tool forces: the bed's, the scene builders
(bins, openers, motions), the run loop and its checkpoints."""

ANALYSIS_SOURCES = ("analysis/*.py",)
"""The modules whose source makes a run's metrics from its results file."""


@functools.cache
def source_sha256(patterns: tuple[str, ...]) -> str:
    """SHA-256 over the path and bytes of every file matching ``patterns`` (glob patterns under
    the ``warpdem`` package), computed once per process."""
    h = hashlib.sha256()
    files = sorted({f for pattern in patterns for f in _PACKAGE.glob(pattern) if f.is_file()})
    for f in files:
        rel = f.relative_to(_PACKAGE).as_posix().encode()
        data = f.read_bytes()
        h.update(len(rel).to_bytes(8, "little") + rel + len(data).to_bytes(8, "little") + data)
    return h.hexdigest()


def run_sources() -> dict[str, str]:
    """What a run record keeps of the source that made it (``run.json`` ``sources``): ``engine``
    (:data:`RUN_ENGINE_SOURCES`) and ``analysis`` (:data:`ANALYSIS_SOURCES`)."""
    return {"engine": source_sha256(RUN_ENGINE_SOURCES), "analysis": source_sha256(ANALYSIS_SOURCES)}
