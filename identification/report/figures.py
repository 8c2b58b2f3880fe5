"""The report's figures: PNG files drawn with matplotlib from a calibration record.

matplotlib is imported only when a figure is drawn, on its own Agg canvas (no pyplot, so
no global backend switch). Past 2,000 data rows the per-row figure shows, per bin of rows,
the band from the smallest to the largest distance and the median, with every outlier
marked. Every number drawn is the record's; only per-pose distances (from its pose table)
and their RMS are computed here.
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

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from .trend import HistoryTrend

__all__ = ["FIGURES", "HISTORY_FIGURE", "NO_SINGULAR_VALUES", "PLOTS", "estimate_groups", "plot_history"]

FIGURES = {
    "histograms": "errors_histogram.png",
    "per_pose": "errors_per_pose.png",
    "estimates": "estimates.png",
    "singular_values": "singular_values.png",
    "accuracy_map": "expected_error_map.png",
}
"""The PNG files of a report, by figure."""
HISTORY_FIGURE = "history_trend.png"
"""The robot's calibrations over time: only in a report given a history (``report --history``)."""

_BEFORE, _AFTER, _OUTLIER = "#7f7f7f", "#1f77b4", "#d62728"
PER_POSE_BARS = 2000
"""Up to this many data rows the per-row figure has a bar each; past it, bands per bin."""
PER_POSE_BINS = 500



def _figure(width_in: float, height_in: float) -> Figure:
    """A figure on its own Agg canvas, its axes placed by the caller with :func:`_margins`:
    no automatic layout (constrained layout measured every label, 40% of the figures' time)."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as err:
        raise CalibrationError("the HTML report needs matplotlib: pip install matplotlib") from err
    fig = Figure(figsize=(width_in, height_in), dpi=110)
    FigureCanvasAgg(fig)
    return fig


def _margins(fig: Figure, left: float, right: float, bottom: float, top: float,
             wspace: float = 0.0, hspace: float = 0.0) -> None:
    """Fixed margins and gaps between the axes of ``fig``'s grid, all in inches."""
    width, height = fig.get_size_inches()
    spec = fig.axes[0].get_subplotspec()
    assert spec is not None, "axes placed by fig.subplots"
    rows, cols = spec.get_gridspec().get_geometry()
    axis_w = (width - left - right - (cols - 1) * wspace) / cols
    axis_h = (height - bottom - top - (rows - 1) * hspace) / rows
    fig.subplots_adjust(left=left / width, right=1 - right / width, bottom=bottom / height,
                        top=1 - top / height, wspace=wspace / axis_w, hspace=hspace / axis_h)


def _save(fig: Figure, path: Path) -> None:
    """The PNG at zlib level 1: 10-25% larger than the default 6, written in half the time."""
    fig.savefig(path, pil_kwargs={"compress_level": 1})


def _legend_above(ax: Axes) -> None:
    """The legend above the axes' top right corner, the title at the left: outside the axes,
    so no line drawn in them (a histogram's max, the outlier threshold) runs through it."""
    ax.legend(frameon=False, loc="lower right", bbox_to_anchor=(1.0, 1.0), borderaxespad=0.2,
              fontsize="small")


def plot_histograms(r: CalibrationRecord, path: Path) -> None:
    inliers = ~r.poses.outlier
    fig = _figure(10, 3.8)
    panels = (
        (r.poses.nominal_distance_mm[inliers], "before: nominal model, registered", _BEFORE),
        (r.poses.calibrated_distance_mm[inliers], "after: calibrated model", _AFTER),
    )
    for ax, (dist, title, color) in zip(fig.subplots(1, 2), panels):
        ax.hist(dist, bins=min(40, max(10, int(np.sqrt(dist.size)) + 1)), color=color, edgecolor="white")
        value = rms(dist)
        ax.axvline(value, color="black", linestyle="--", linewidth=1.2, label=f"RMS {value:.4g} mm")
        ax.axvline(dist.max(), color="black", linestyle=":", linewidth=1.2, label=f"max {dist.max():.4g} mm")
        ax.set_title(title, loc="left", fontsize="medium")
        ax.set_xlabel("distance, model to measured point (mm)")
        ax.set_ylabel("poses (count)")
        ax.set_xlim(left=0)
        _legend_above(ax)
    left_out = f"; {plural(len(r.outliers), 'outlier')} left out, see the table" if r.outliers else ""
    fig.suptitle(f"Position error over the {int(inliers.sum())} poses of the fit{left_out}")
    _margins(fig, left=0.6, right=0.15, bottom=0.5, top=0.85, wspace=0.75)
    _save(fig, path)


def plot_per_pose(r: CalibrationRecord, path: Path) -> None:
    rows = np.arange(1, len(r.poses.measured_mm) + 1)
    flags = r.poses.outlier
    fig = _figure(10, 5.2)
    top, bottom = fig.subplots(2, 1, sharex=True)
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
            ax.plot(rows[flags], dist[flags], "v", color=_OUTLIER, markersize=7,
                    label="outlier (left out of the fit)")
        ax.set_title(title, loc="left", fontsize="medium")
        ax.set_ylabel("distance (mm)")
        ax.grid(axis="y", alpha=0.3)
    after = r.poses.calibrated_distance_mm
    threshold_mm = r.outlier_rejection.threshold_mm
    if threshold_mm is not None and r.measurement.distance_unit == "mm":  # else not a distance in mm
        bottom.axhline(threshold_mm, color=_OUTLIER, linestyle="--", linewidth=1,
                       label=f"outlier threshold {threshold_mm:.3g} mm (distance to the robust fit)")
    if flags.any() and (~flags).any() and after[flags].max() > 3 * after[~flags].max():
        bottom.set_yscale("log")
        bottom.set_ylabel("distance (mm, log scale)")
    for ax in (top, bottom):
        if ax.get_legend_handles_labels()[0]:
            _legend_above(ax)
    bottom.set_xlabel("data row (1-based, data rows only)")
    bottom.set_xlim(0.5, rows[-1] + 0.5)
    _margins(fig, left=0.7, right=0.15, bottom=0.5, top=0.5, hspace=0.6)
    _save(fig, path)


def _bars(ax: Axes, rows: NDArray[np.intp], dist: NDArray[np.float64], color: str,
          flags: NDArray[np.bool_]) -> None:
    """A bar of width 1 per row, outliers' bars red: the inliers' bars as one filled step
    outline (one polygon, not a patch per row: 500 bars drew in 1 s), the outliers' on top."""
    ax.stairs(np.where(flags, 0.0, dist), np.append(rows - 0.5, rows[-1] + 0.5), baseline=0.0,
              fill=True, color=color, linewidth=0)
    if flags.any():
        ax.bar(rows[flags], dist[flags], width=1.0, color=_OUTLIER, linewidth=0)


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
    ax.fill_between(centre, low, high, color=color, alpha=0.3, linewidth=0,
                    label=f"min to max per {len(rows) // PER_POSE_BINS} rows")
    ax.plot(centre, p95, color=color, linewidth=0.8, linestyle="--", label="95th percentile")
    ax.plot(centre, mid, color=color, linewidth=1.0, label="median")


def estimate_groups(estimates: tuple[Estimate, ...]) -> list[tuple[str, str, float, list[Estimate]]]:
    """(title, display unit, factor from the stored unit, estimates), translations first."""
    trans = [e for e in estimates if e.unit == "mm"]
    rots = [e for e in estimates if e.unit == "rad"]
    other = [e for e in estimates if e.unit not in ("mm", "rad")]
    groups = [("translations", "mm", 1.0, trans), ("rotations", "mrad", 1e3, rots)]
    groups += [(f"other ({unit})", unit, 1.0, [e for e in other if e.unit == unit])
               for unit in sorted({e.unit for e in other})]
    return [g for g in groups if g[3]]


def plot_estimates(r: CalibrationRecord, path: Path) -> None:
    groups = estimate_groups(r.estimates)
    rows = max((len(g[3]) for g in groups), default=1)
    fig = _figure(10, 1.3 + 0.28 * rows)
    axes = fig.subplots(1, max(1, len(groups)), squeeze=False)[0]
    for ax, (title, unit, factor, items) in zip(axes, groups):
        y = np.arange(len(items))
        values = np.array([e.value for e in items]) * factor
        errors = 2 * np.array([e.std for e in items]) * factor
        ax.axvline(0, color="black", linewidth=0.8)
        ax.errorbar(values, y, xerr=errors, fmt="o", color=_AFTER, ecolor=_OUTLIER, elinewidth=2,
                    capsize=4, markersize=4)
        ax.set_yticks(y, [e.name for e in items], fontsize="small")
        ax.set_ylim(len(items) - 0.5, -0.5)
        ax.set_xlabel(f"estimate ({unit}); red bars: ±2 std")
        ax.set_title(f"{title} ({unit})")
        ax.grid(axis="x", alpha=0.3)
    names_in = 0.2 + 0.065 * max((len(e.name) for e in r.estimates), default=0)  # the y tick labels
    _margins(fig, left=names_in, right=0.15, bottom=0.5, top=0.3, wspace=names_in + 0.1)
    _save(fig, path)


NO_SINGULAR_VALUES = "no singular values (report.json lists none)"


def plot_singular_values(r: CalibrationRecord, path: Path) -> None:
    s = np.sort(np.asarray(r.observability.singular_values, float))[::-1]
    fig = _figure(7, 3.8)
    ax = fig.subplots()
    _margins(fig, left=0.95, right=0.15, bottom=0.5, top=0.5)
    if s.size == 0:  # draw what exists: an empty frame that says so
        ax.text(0.5, 0.5, NO_SINGULAR_VALUES, ha="center", va="center", transform=ax.transAxes)
        ax.set_axis_off()
        _save(fig, path)
        return
    i = np.arange(1, s.size + 1)
    ax.semilogy(i, s, "o-", color=_AFTER)
    ax.margins(y=0.15)
    ax.annotate(f"s_1 = {s[0]:.3g}", (i[0], s[0]), textcoords="offset points", xytext=(6, 6),
                ha="left", va="bottom")
    ax.annotate(f"s_L = {s[-1]:.3g}", (i[-1], s[-1]), textcoords="offset points", xytext=(-6, -6),
                ha="right", va="top")
    ax.set_xlabel("index i (largest first)")
    ax.set_ylabel("singular value s_i (dimensionless)")
    ax.set_title(f"Scaled identification Jacobian, {r.n_poses} poses, {s.size} parameters:\n"
                 f"s_1 / s_L = {s[0] / s[-1]:.4g}", fontsize="medium")
    ax.set_xticks(i if s.size <= 30 else i[:: max(1, s.size // 15)])
    from matplotlib.ticker import FuncFormatter, NullFormatter

    plain = FuncFormatter(lambda value, _: f"{value:g}")
    ax.yaxis.set_major_formatter(plain)  # 0.2, not 2 x 10^-1
    ax.yaxis.set_minor_formatter(plain if s[0] < 30 * s[-1] else NullFormatter())
    ax.grid(True, which="both", alpha=0.3)
    _save(fig, path)


def plot_accuracy_map(r: CalibrationRecord, path: Path) -> None:
    """The expected error of the calibrated model across the workspace (identified covariance)."""
    from ..accuracy import record_prediction

    try:
        p, _ = record_prediction(r)
    except CalibrationError as err:  # an instrument with parameters of its own, a weighted point
        fig = _figure(6, 1.5)  # text only: no axes to place
        why = str(err).split(": ", 1)[-1]
        fig.text(0.5, 0.5, f"expected-error map: not computed for this measurement\n{why}",
                 ha="center", va="center", fontsize=8, wrap=True)
        _save(fig, path)
        return
    fig = _figure(10, 4.2)
    axes = fig.subplots(1, 2)
    _margins(fig, left=0.7, right=0.8, bottom=0.5, top=0.55, wspace=1.1)  # before the colorbar takes its part
    order = np.argsort(p.per_pose_rms_mm)  # the largest drawn last, on top
    xyz = p.workspace_mm[order]
    for ax, (i, j, label) in zip(axes, ((0, 1, "top view: x, y"), (0, 2, "side view: x, z"))):
        dots = ax.scatter(xyz[:, i], xyz[:, j], c=p.per_pose_rms_mm[order], s=9, cmap="viridis")
        ax.set_xlabel(f"{'xyz'[i]} (mm, robot base frame)")
        ax.set_ylabel(f"{'xyz'[j]} (mm)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(label, fontsize="medium")
    fig.colorbar(dots, ax=axes, label="expected error sqrt(tr(J_v C J_v^T)) (mm)")
    fig.suptitle(f"Expected error of the calibrated model at {len(p.per_pose_rms_mm)} random poses of the "
                 "calibrated range: "
                 f"RMS {p.rms_mm:.3g} mm, 95th percentile {p.p95_mm:.3g} mm", fontsize="medium")
    _save(fig, path)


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
    top, bottom = fig.subplots(2, 1, sharex=True)
    heldout = [(i, e.heldout_rms_mm) for i, e in zip(at, entries) if e.heldout_rms_mm is not None]
    if heldout:
        top.plot(*zip(*heldout), "o-", color=_AFTER, label="held-out RMS (cross-validated)")
    top.plot(at, [e.residual_rms_mm for e in entries], "s--", color=_BEFORE, label="residual RMS of the fit")
    if trend.current is not None:
        mine = [i for i, e in zip(at, entries) if e.id == trend.current]
        top.axvline(mine[0], color="black", linewidth=0.8, linestyle=":", label="this calibration")
    top.set_ylabel("RMS (mm)")
    top.set_ylim(0, 1.15 * max([e.residual_rms_mm for e in entries] + [v for _, v in heldout]))
    top.set_title(f"Calibrations of robot {trend.robot} ({len(entries)})", loc="left", fontsize="medium")
    if trend.drifts:
        middle = at[:-1] + 0.5
        change = np.array([d.change_rms_mm for d in trend.drifts])
        band = 2 * np.array([d.uncertainty_mm for d in trend.drifts])
        bottom.errorbar(middle, change, yerr=band, fmt="o", color=_AFTER, ecolor=_AFTER, capsize=4,
                        label="tool-position change, RMS ± 2 u")
        drifted = np.array([d.verdict == "drifted" for d in trend.drifts])
        if drifted.any():
            bottom.plot(middle[drifted], change[drifted], "o", color=_OUTLIER, markersize=9,
                        label="drifted", zorder=3)
    else:
        bottom.text(0.5, 0.5, "one calibration: no change to show yet", ha="center", va="center",
                    transform=bottom.transAxes)
    bottom.axhline(trend.tolerance_mm, color=_OUTLIER, linestyle="--", linewidth=1,
                   label=f"tolerance {trend.tolerance_mm:g} mm")
    highest = max([trend.tolerance_mm] + [d.change_rms_mm + 2 * d.uncertainty_mm for d in trend.drifts])
    bottom.set_ylim(0, 1.15 * highest)
    bottom.set_ylabel("change from the previous (mm)")
    bottom.set_xticks(at, [f"#{e.id}\n{e.created[:10]}" for e in entries], fontsize="small")
    bottom.set_xlim(0.5, len(entries) + 0.5)
    bottom.set_xlabel("calibration (history id, date)")
    for ax in (top, bottom):
        ax.grid(axis="y", alpha=0.3)
        _legend_above(ax)
    _margins(fig, left=0.7, right=0.15, bottom=0.9, top=0.75, hspace=0.85)
    _save(fig, path)
