"""The metrics of a tool pass (``metrics.json`` of a run): :func:`~warpdem.analysis.compute_all`
of the particles before and after the pass, with the experiment's analysis parameters, the
primary tool's force statistics and every other tool's.

An experiment's ``analysis_parameters()`` gives keywords of :func:`compute_all` (listed in
:data:`ANALYSIS_PARAMETERS`); the pass supplies the rest (tool forces, original layers, bonds).
A key that is not one of them is an error naming it, never silently dropped.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from ..errors import ConfigError
from .metrics import compute_all, tool_force_statistics

__all__ = ["ANALYSIS_PARAMETERS", "check_analysis_parameters", "pass_metrics", "profile_parameters"]

ANALYSIS_PARAMETERS = (
    "y_edges", "x_range", "surface_z", "opener_width", "row_spacing", "height_tol", "displacement_threshold",
    "slice_length", "slice_statistic", "y_center", "cell_width", "voidage_ratio_threshold", "seed_zone",
    "force_window",
)
"""The keywords of :func:`compute_all` an experiment's analysis parameters may set."""


def check_analysis_parameters(params: Mapping[str, Any]) -> dict[str, Any]:
    """``params`` as a dict, or :class:`ConfigError` naming the first key that is not one of
    :data:`ANALYSIS_PARAMETERS`."""
    for key in params:
        if key not in ANALYSIS_PARAMETERS:
            raise ConfigError(f"analysis parameter {key!r}: not a keyword of compute_all an experiment sets "
                              f"(those are {', '.join(ANALYSIS_PARAMETERS)})")
    return dict(params)


def profile_parameters(params: Mapping[str, Any]) -> dict[str, Any] | None:
    """The keywords of :func:`~warpdem.analysis.furrow_profile` among the analysis parameters
    ``params`` (``y_edges`` (m), ``x_range`` (m) and those of the optional ones that are set),
    or None when ``y_edges`` or ``x_range`` is missing (no furrow to profile)."""
    if "y_edges" not in params or "x_range" not in params:
        return None
    return {k: params[k] for k in ("y_edges", "x_range", "displacement_threshold", "slice_length",
                                   "slice_statistic") if k in params}


def pass_metrics(
    params: Mapping[str, Any],
    before: np.ndarray,
    after: np.ndarray,
    radii: np.ndarray,
    tags: np.ndarray,
    time: np.ndarray,
    force: np.ndarray,
    tool_names: list[str],
    primary: str,
    bonds: tuple[int, int] | None = None,
    log: Callable[[str], None] = lambda msg: None,
) -> tuple[dict, str | None]:
    """The metrics of a pass: :func:`compute_all` of the particles ``before`` and ``after`` it
    (positions (N, 3) m, ``radii`` m, ``tags`` the original layer of each) with the analysis
    parameters ``params`` (:func:`check_analysis_parameters`), the force statistics of the
    ``primary`` tool and, prefixed ``<name>_``, of every other one. ``time`` (s) and ``force``
    (N, (T, tools, 3)) are the block-mean tool forces; ``bonds`` is (broken, total). Returns
    (metrics, the first error of a metric that could not be computed). A ``primary`` that is not
    one of ``tool_names`` is a :class:`ConfigError`."""
    params = check_analysis_parameters(params)
    t, f = time, force
    if tool_names and primary not in tool_names:
        raise ConfigError(f"primary tool {primary!r}: not one of the tools {tool_names}")
    i = tool_names.index(primary) if tool_names else 0
    pass_data: dict[str, Any] = {}
    if tool_names and len(t):
        pass_data.update(time=t, force=f[:, i])
    if params.get("seed_zone") is not None:
        pass_data["original_layers"] = tags
    if bonds is not None:
        pass_data.update(broken_bonds=bonds[0], total_bonds=bonds[1])
    window = params.get("force_window")
    if window is not None and len(t):
        # the last sample ends up to one block before the end of the pass: keep the window
        # inside the series (the statistics are over the samples inside it anyway)
        w0, w1 = max(float(window[0]), float(t[0])), min(float(window[1]), float(t[-1]))
        if w1 > w0:
            window = params["force_window"] = (w0, w1)
    error = None
    metrics: dict = {}
    try:
        metrics = compute_all(before, radii, after, radii, **params, **pass_data)
    except (ValueError, TypeError) as exc:
        error = f"compute_all: {exc}"
    if window is not None and len(t):
        for j, name in enumerate(tool_names):
            if j == i:
                continue
            try:
                stats = tool_force_statistics(t, f[:, j], window)
                metrics.update({f"{name}_{k}": v for k, v in stats.items()})
            except ValueError as exc:
                error = error or f"tool_force_statistics({name}): {exc}"
    if error:
        log(f"warpdem: warning: metrics incomplete: {error}")
    return metrics, error
