"""The metrics of a tool pass (``metrics.json`` of a run): :func:`~warpdem.analysis.compute_all`
of the particles before and after the pass, with the experiment's analysis parameters, the
primary tool's force statistics and every other tool's.

An experiment's ``analysis_parameters()`` gives keywords of :func:`compute_all` (listed in
:data:`ANALYSIS_PARAMETERS`); the pass supplies the rest (tool forces, original layers, bonds).
A key that is not one of them is an error naming it, never silently dropped.

Several openers: ``analysis_parameters()["openers"]`` maps each opener's name to the keywords
that differ for it (its own window ``y_edges``, ``y_center``, ``y_bounds``, ``opener_width``,
``force_window``, ``seed_zone``, ...); every furrow metric and force statistic of each is then
given prefixed ``<name>_`` (``front_cross_section_area_m2``, ``rear_draught_mean_N``), the
primary's also unprefixed. A tool that is not among them (not an opener) gets only its force
statistics, prefixed.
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
    "force_window", "y_bounds", "openers",
)
"""The keywords of :func:`compute_all` an experiment's analysis parameters may set."""


def check_analysis_parameters(params: Mapping[str, Any]) -> dict[str, Any]:
    """``params`` as a dict, or :class:`ConfigError` naming the first key that is not one of
    :data:`ANALYSIS_PARAMETERS`."""
    def check(table: Mapping[str, Any], where: str) -> None:
        for key in table:
            if key not in ANALYSIS_PARAMETERS or (where and key == "openers"):
                raise ConfigError(f"analysis parameter {where}{key!r}: not a keyword of compute_all an experiment "
                                  f"sets (those are {', '.join(ANALYSIS_PARAMETERS)})")

    check(params, "")
    for name, table in (params.get("openers") or {}).items():
        if not isinstance(table, Mapping):
            raise ConfigError(f"analysis parameter openers[{name!r}]: must be a table of keywords, "
                              f"got {type(table).__name__}")
        check(table, f"openers[{name!r}].")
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
    volumes: np.ndarray | None = None,
) -> tuple[dict, str | None]:
    """The metrics of a pass: :func:`compute_all` of the particles ``before`` and ``after`` it
    (positions (N, 3) m, ``radii`` m, ``tags`` the original layer of each) with the analysis
    parameters ``params`` (:func:`check_analysis_parameters`), the force statistics of the
    ``primary`` tool and, prefixed ``<name>_``, of every other one. ``time`` (s) and ``force``
    (N, (T, tools, 3)) are the block-mean tool forces; ``bonds`` is (broken, total); ``volumes``
    each particle's solid volume (m^3; default the spheres'; a multi-sphere body's components
    share its volume, :attr:`warpdem.model.Model.particle_volume`). With
    ``params["openers"]`` every opener named there gets its own furrow metrics and force
    statistics, prefixed (module docstring). Returns (metrics, the first error of a metric that
    could not be computed). A ``primary`` that is not one of ``tool_names``, or an opener that
    is not a tool, is a :class:`ConfigError`."""
    params = check_analysis_parameters(params)
    per_opener: dict[str, Mapping[str, Any]] = dict(params.pop("openers", None) or {})
    t, f = time, force
    if tool_names and primary not in tool_names:
        raise ConfigError(f"primary tool {primary!r}: not one of the tools {tool_names}")
    for name in per_opener:
        if name not in tool_names:
            raise ConfigError(f"analysis parameter openers[{name!r}]: not one of the tools {tool_names}")
    i = tool_names.index(primary) if tool_names else 0

    def in_series(window: Any) -> Any:
        # the last sample ends up to one block before the end of the pass: keep the window
        # inside the series (the statistics are over the samples inside it anyway)
        if window is None or not len(t):
            return window
        w0, w1 = max(float(window[0]), float(t[0])), min(float(window[1]), float(t[-1]))
        return (w0, w1) if w1 > w0 else window

    def data_of(j: int, kw: Mapping[str, Any], with_bonds: bool) -> dict[str, Any]:
        out: dict[str, Any] = {}
        if tool_names and len(t):
            out.update(time=t, force=f[:, j])
        if kw.get("seed_zone") is not None:
            out["original_layers"] = tags
        if with_bonds and bonds is not None:
            out.update(broken_bonds=bonds[0], total_bonds=bonds[1])
        if volumes is not None:
            out["volumes"] = volumes
        return out

    if "force_window" in params:
        params["force_window"] = in_series(params["force_window"])
    window = params.get("force_window")
    error = None
    metrics: dict = {}
    try:
        metrics = compute_all(before, radii, after, radii, **params, **data_of(i, params, True))
    except (ValueError, TypeError) as exc:
        error = f"compute_all: {exc}"
    prefixed: dict = {}
    for name, own in per_opener.items():
        j = tool_names.index(name)
        if j == i:
            if metrics:
                prefixed.update({f"{name}_{k}": v for k, v in metrics.items() if k != "broken_bond_fraction"})
            continue
        kw = {**params, **own}
        kw["force_window"] = in_series(kw.get("force_window"))
        try:
            got = compute_all(before, radii, after, radii, **kw, **data_of(j, kw, False))
            prefixed.update({f"{name}_{k}": v for k, v in got.items()})
        except (ValueError, TypeError) as exc:
            error = error or f"compute_all({name}): {exc}"
    if window is not None and len(t):
        for j, name in enumerate(tool_names):
            if j == i or name in per_opener:
                continue
            try:
                stats = tool_force_statistics(t, f[:, j], window)
                prefixed.update({f"{name}_{k}": v for k, v in stats.items()})
            except ValueError as exc:
                error = error or f"tool_force_statistics({name}): {exc}"
    metrics.update(prefixed)
    if error:
        log(f"warpdem: warning: metrics incomplete: {error}")
    return metrics, error
