"""The report's figures: SVG files drawn from a calibration record (:mod:`.svg`, numpy only).

Past 2,000 data rows the per-row figure shows, per bin of rows, the band from the smallest
to the largest distance and the median, with every outlier marked. Every number drawn is
the record's; only per-pose distances (from its pose table) and their RMS are computed here.
Each figure is a :class:`~.svg.Chart` of the record's numbers in data units, written as
SVG text (a browser draws it: no plotting library, no rasteriser).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import CalibrationError

from ..metrics import rms
from ..record import CalibrationRecord, Estimate
from ..spelling import plural
from .svg import Axes, Chart, colormap

if TYPE_CHECKING:
    from .trend import HistoryTrend

__all__ = ["FIGURES", "HISTORY_FIGURE", "NO_SINGULAR_VALUES", "PLOTS", "estimate_groups", "plot_history"]

FIGURES = {
    "histograms": "errors_histogram.svg",
    "per_pose": "errors_per_pose.svg",
    "estimates": "estimates.svg",
    "singular_values": "singular_values.svg",
    "accuracy_map": "expected_error_map.svg",
}
"""The SVG files of a report, by figure."""
HISTORY_FIGURE = "history_trend.svg"
"""The robot's calibrations over time: only in a report given a history (``report --history``)."""

_BEFORE, _AFTER, _OUTLIER = "#7f7f7f", "#1f77b4", "#d62728"
PER_POSE_BARS = 2000
"""Up to this many data rows the per-row figure has a bar each; past it, bands per bin."""
PER_POSE_BINS = 500
DPI = 110
"""Pixels per inch of the figures' sizes and margins (as the PNGs of before)."""


def _figure(width_in: float, height_in: float) -> Chart:
    """An empty chart of ``width_in`` x ``height_in`` inches."""
    return Chart(width_in * DPI, height_in * DPI)


def _margins(fig: Chart, rows: int, cols: int, left: float, right: float, bottom: float, top: float,
             wspace: float = 0.0, hspace: float = 0.0) -> list[Axes]:
    """A grid of axes inside fixed margins and gaps, all in inches."""
    return fig.grid(rows, cols, left * DPI, right * DPI, bottom * DPI, top * DPI, wspace * DPI, hspace * DPI)



def plot_histograms(r: CalibrationRecord, path: Path) -> None:
    inliers = ~r.poses.outlier
    fig = _figure(10, 3.8)
    panels = (
        (r.poses.nominal_distance_mm[inliers], "before: nominal model, registered", _BEFORE),
        (r.poses.calibrated_distance_mm[inliers], "after: calibrated model", _AFTER),
    )
    axes = _margins(fig, 1, 2, left=0.6, right=0.15, bottom=0.5, top=0.85, wspace=0.75)
    for ax, (dist, title, color) in zip(axes, panels):
        counts, edges = np.histogram(dist, bins=min(40, max(10, int(np.sqrt(dist.size)) + 1)))
        ax.add("bars", (edges[:-1] + edges[1:]) / 2, counts, extra=np.diff(edges), color=color,
               edgecolor="white")
        value = rms(dist)
        ax.add("vline", value, 0, label=f"RMS {value:.4g} mm", linestyle="--", linewidth=1.2)
        ax.add("vline", dist.max(), 0, label=f"max {dist.max():.4g} mm", linestyle=":", linewidth=1.2)
        ax.title, ax.title_loc = title, "left"
        ax.xlabel, ax.ylabel = "distance, model to measured point (mm)", "poses (count)"
        ax.xlim, ax.legend = (0.0, None), True
    left_out = f"; {plural(len(r.outliers), 'outlier')} left out, see the table" if r.outliers else ""
    fig.title = f"Position error over the {int(inliers.sum())} poses of the fit{left_out}"
    fig.save(path)


def plot_per_pose(r: CalibrationRecord, path: Path) -> None:
    rows = np.arange(1, len(r.poses.measured_mm) + 1)
    flags = r.poses.outlier
    fig = _figure(10, 5.2)
    top, bottom = _margins(fig, 2, 1, left=0.7, right=0.15, bottom=0.5, top=0.5, hspace=0.6)
    panels = (
        (top, r.poses.nominal_distance_mm, "before: nominal model, registered", _BEFORE),
        (bottom, r.poses.calibrated_distance_mm, "after: calibrated model", _AFTER),
    )
    for ax, dist, title, color in panels:
        if len(rows) <= PER_POSE_BARS:
            _bars(ax, rows, dist, color, flags)
        else:
            _binned(ax, rows, dist, color)
        if flags.any():
            ax.add("line", rows[flags], dist[flags], label="outlier (left out of the fit)", color=_OUTLIER,
                   linestyle="", marker="v", markersize=7)
        ax.title, ax.title_loc, ax.ylabel, ax.grid = title, "left", "distance (mm)", "y"
        ax.xlim = (0.5, rows[-1] + 0.5)
    after = r.poses.calibrated_distance_mm
    threshold_mm = r.outlier_rejection.threshold_mm
    if threshold_mm is not None and r.measurement.distance_unit == "mm":  # else not a distance in mm
        bottom.add("hline", 0, threshold_mm, color=_OUTLIER, linestyle="--", linewidth=1,
                   label=f"outlier threshold {threshold_mm:.3g} mm (distance to the robust fit)")
    if flags.any() and (~flags).any() and after[flags].max() > 3 * after[~flags].max():
        bottom.ylog, bottom.ylabel = True, "distance (mm, log scale)"
    for ax in (top, bottom):
        ax.legend = any(m.label for m in ax.marks)
    top.xticks = (np.array([]), [])  # shared with the lower axes, which label them
    bottom.xlabel = "data row (1-based, data rows only)"
    fig.save(path)


def _bars(ax: Axes, rows: NDArray[np.intp], dist: NDArray[np.float64], color: str,
          flags: NDArray[np.bool_]) -> None:
    """A bar of width 1 per row, outliers' bars red: the inliers' bars as one filled step
    outline (one path, not a rectangle per row), the outliers' on top."""
    ax.add("steps", rows, np.where(flags, 0.0, dist), extra=np.append(rows - 0.5, rows[-1] + 0.5),
           color=color)
    if flags.any():
        ax.add("bars", rows[flags], dist[flags], extra=np.ones(int(flags.sum())), color=_OUTLIER)


def _binned(ax: Axes, rows: NDArray[np.intp], dist: NDArray[np.float64], color: str) -> None:
    """Too many rows for a bar each: per bin of consecutive rows, the band from the smallest
    to the largest distance, its median and 95th percentile; outliers are marked on top by
    the caller."""
    edges = np.linspace(0, len(rows), PER_POSE_BINS + 1).round().astype(int)
    low, mid, p95, high, centre = (np.empty(PER_POSE_BINS) for _ in range(5))
    for i, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
        part = dist[a:b]
        low[i], high[i] = part.min(), part.max()
        mid[i], p95[i] = np.percentile(part, [50, 95])
        centre[i] = (rows[a] + rows[b - 1]) / 2
    sizes = sorted({int(b - a) for a, b in zip(edges[:-1], edges[1:])})
    per = str(sizes[0]) if len(sizes) == 1 else f"{sizes[0]}-{sizes[-1]}"
    ax.add("band", centre, low, extra=high, color=color, alpha=0.3, label=f"min to max per {per} rows")
    ax.add("line", centre, p95, color=color, linewidth=0.8, linestyle="--", label="95th percentile")
    ax.add("line", centre, mid, color=color, linewidth=1.0, label="median")


def estimate_groups(estimates: tuple[Estimate, ...]) -> list[tuple[str, str, float, list[Estimate]]]:
    """(title, display unit, factor from the stored unit, estimates), translations first; the
    title without its unit (a heading adds it)."""
    trans = [e for e in estimates if e.unit == "mm"]
    rots = [e for e in estimates if e.unit == "rad"]
    other = [e for e in estimates if e.unit not in ("mm", "rad")]
    groups = [("translations", "mm", 1.0, trans), ("rotations", "mrad", 1e3, rots)]
    groups += [("other", unit, 1.0, [e for e in other if e.unit == unit])
               for unit in sorted({e.unit for e in other})]
    return [g for g in groups if g[3]]


ESTIMATES_PANEL_IN = 2.6
"""The least width of a panel of the estimates figure (its x label, 'estimate (UNIT); red bars:
±2 std', fits): the figure widens beyond 10 in for a model with many units (a generalized one)."""


def plot_estimates(r: CalibrationRecord, path: Path) -> None:
    groups = estimate_groups(r.estimates)
    rows = max((len(g[3]) for g in groups), default=1)
    names_in = 0.2 + 0.065 * max((len(e.name) for e in r.estimates), default=0)  # the y tick labels
    cols = max(1, len(groups))
    fig = _figure(max(10.0, names_in + 0.15 + (cols - 1) * (names_in + 0.1) + cols * ESTIMATES_PANEL_IN),
                  1.3 + 0.28 * rows)
    axes = _margins(fig, 1, cols, left=names_in, right=0.15, bottom=0.5, top=0.3,
                    wspace=names_in + 0.1)
    for ax, (title, unit, factor, items) in zip(axes, groups):
        y = np.arange(len(items))
        values = np.array([e.value for e in items]) * factor
        errors = 2 * np.array([e.std for e in items]) * factor
        ax.add("vline", 0, 0, color="black", linewidth=0.8)
        ax.add("xerr", values, y, extra=errors, color=_AFTER, ecolor=_OUTLIER, elinewidth=2, capsize=4,
               markersize=4)
        ax.yticks = (y.astype(float), [e.name for e in items])
        ax.ylim = (len(items) - 0.5, -0.5)
        ax.xlabel = f"estimate ({unit}); red bars: ±2 std"
        ax.title, ax.grid = f"{title} ({unit})", "x"
    fig.save(path)


NO_SINGULAR_VALUES = "no singular values (report.json lists none)"


def plot_singular_values(r: CalibrationRecord, path: Path) -> None:
    s = np.sort(np.asarray(r.observability.singular_values, float))[::-1]
    fig = _figure(7, 3.8)
    (ax,) = _margins(fig, 1, 1, left=0.95, right=0.15, bottom=0.5, top=0.5)
    if s.size == 0:  # draw what exists: an empty frame that says so
        fig.axes.clear()
        fig.texts.append((fig.width / 2, fig.height / 2, NO_SINGULAR_VALUES, 12.0))
        fig.save(path)
        return
    i = np.arange(1, s.size + 1)
    ax.add("line", i, s, color=_AFTER, marker="o")
    ax.ylog, ax.y_margin = True, 0.15
    ax.add("text", 0.03, 0.93, text=f"s_1 = {s[0]:.3g}", anchor="start")
    ax.add("text", 0.97, 0.07, text=f"s_L = {s[-1]:.3g}", anchor="end")
    ax.xlabel, ax.ylabel = "index i (largest first)", "singular value s_i (dimensionless)"
    ax.title = (f"Scaled identification Jacobian, {r.n_poses} poses, {s.size} parameters:\n"
                f"s_1 / s_L = {s[0] / s[-1]:.4g}")
    ticks = i if s.size <= 30 else i[:: max(1, s.size // 15)]
    ax.xticks = (ticks.astype(float), [str(t) for t in ticks])
    ax.grid = "both"
    fig.save(path)


def plot_accuracy_map(r: CalibrationRecord, path: Path) -> None:
    """The expected error of the calibrated model across the workspace (identified covariance)."""
    from ..accuracy import record_prediction

    try:
        p, _ = record_prediction(r)
    except CalibrationError as err:  # an instrument with parameters of its own, a weighted point
        fig = _figure(6, 1.5)  # text only: no axes
        why = str(err).split(": ", 1)[-1]
        fig.texts.append((fig.width / 2, fig.height / 2 - 6,
                          f"expected-error map: not computed for this measurement\n{why}", 10.0))
        fig.save(path)
        return
    fig = _figure(10, 4.2)
    axes = _margins(fig, 1, 2, left=0.7, right=1.5, bottom=0.5, top=0.55, wspace=1.1)
    order = np.argsort(p.per_pose_rms_mm)  # the largest drawn last, on top
    xyz, value = p.workspace_mm[order], p.per_pose_rms_mm[order]
    low, high = float(value.min()), float(value.max())
    for ax, (i, j, label) in zip(axes, ((0, 1, "top view: x, y"), (0, 2, "side view: x, z"))):
        ax.add("dots", xyz[:, i], xyz[:, j], colors=colormap(value, low, high), markersize=3.3)
        ax.xlabel = f"{'xyz'[i]} (mm, robot base frame)"
        ax.ylabel = f"{'xyz'[j]} (mm)"
        ax.equal, ax.title = True, label
    fig.colorbar = ((fig.width - 1.3 * DPI, axes[0].top, 0.15 * DPI, axes[0].height), low, high,
                    "expected error sqrt(tr(J_v C J_v^T)) (mm)")
    fig.title = (f"Expected error of the calibrated model at {len(p.per_pose_rms_mm)} random poses of the "
                 "calibrated range: "
                 f"RMS {p.rms_mm:.3g} mm, 95th percentile {p.p95_mm:.3g} mm")
    fig.save(path)


PLOTS: dict[str, Callable[[CalibrationRecord, Path], None]] = {
    "histograms": plot_histograms,
    "per_pose": plot_per_pose,
    "estimates": plot_estimates,
    "singular_values": plot_singular_values,
    "accuracy_map": plot_accuracy_map,
}
"""Each figure's plot, by the keys of :data:`FIGURES`."""


def plot_history(trend: HistoryTrend, path: Path) -> None:
    """The robot's calibrations in order: each one's held-out and residual RMS (top); between
    consecutive ones the tool-position change, +-2 u, against the tolerance (bottom)."""
    entries = trend.entries
    at = np.arange(1, len(entries) + 1)
    fig = _figure(10, 5.6)
    top, bottom = _margins(fig, 2, 1, left=0.7, right=0.15, bottom=0.9, top=0.75, hspace=0.85)
    heldout = [(i, e.heldout_rms_mm) for i, e in zip(at, entries) if e.heldout_rms_mm is not None]
    if heldout:
        at_heldout, heldout_mm = zip(*heldout)
        top.add("line", at_heldout, heldout_mm, color=_AFTER, marker="o",
                label="held-out RMS (cross-validated)")
    top.add("line", at, [e.residual_rms_mm for e in entries], color=_BEFORE, marker="s", linestyle="--",
            label="residual RMS of the fit")
    if trend.current is not None:
        mine = [i for i, e in zip(at, entries) if e.id == trend.current]
        top.add("vline", mine[0], 0, color="black", linewidth=0.8, linestyle=":", label="this calibration")
    top.ylabel = "RMS (mm)"
    top.ylim = (0.0, 1.15 * max([e.residual_rms_mm for e in entries] + [v for _, v in heldout]))
    top.title, top.title_loc = f"Calibrations of robot {trend.robot} ({len(entries)})", "left"
    if trend.drifts:
        middle = at[:-1] + 0.5
        change = np.array([d.change_rms_mm for d in trend.drifts])
        band = 2 * np.array([d.uncertainty_mm for d in trend.drifts])
        bottom.add("yerr", middle, change, extra=band, color=_AFTER, ecolor=_AFTER, capsize=4,
                   label="tool-position change, RMS ± 2 u", linestyle="")
        drifted = np.array([d.verdict == "drifted" for d in trend.drifts])
        if drifted.any():
            bottom.add("line", middle[drifted], change[drifted], color=_OUTLIER, marker="o", markersize=9,
                       linestyle="", label="drifted")
    else:
        bottom.add("text", 0.5, 0.5, text="one calibration: no change to show yet")
    bottom.add("hline", 0, trend.tolerance_mm, color=_OUTLIER, linestyle="--", linewidth=1,
               label=f"tolerance {trend.tolerance_mm:g} mm")
    highest = max([trend.tolerance_mm] + [d.change_rms_mm + 2 * d.uncertainty_mm for d in trend.drifts])
    bottom.ylim = (0.0, 1.15 * highest)
    bottom.ylabel = "change from the previous (mm)"
    for ax in (top, bottom):
        ax.xlim, ax.grid, ax.legend = (0.5, len(entries) + 0.5), "y", True
    top.xticks = (np.array([]), [])
    bottom.xticks = (at.astype(float), [f"#{e.id}\n{e.created[:10]}" for e in entries])
    bottom.xlabel = "calibration (history id, date)"
    fig.save(path)
