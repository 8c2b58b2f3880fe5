"""A calibration report for people: one HTML page and its PNG figures, from report.json and
poses.csv.

    page = write_report("out")       # out/report/report.html, out/report/*.png

The page shows the position errors before (nominal model, best-fit registered) and after
calibration, per pose and as histograms; the estimates with +-2 std error bars (mm and
mrad); which parameters were kept, which were eliminated, by which rule and into what;
the observability of the pose set (singular values of the column-scaled identification
Jacobian, indices O1..O5); outliers, warnings, fixed parameters; and the 3D scene
``DIR/scene.html`` if ``ta40-calib view DIR --no-serve`` has written one.

Everything comes from the calibration record (:mod:`identification.record`: ``DIR/report.json``
and the per-pose side file it names, ``DIR/poses.csv``); only per-pose distances and their
RMS are computed here, from the stored poses. Past 2,000 data rows the per-row figure shows, per bin of
rows, the band from the smallest to the largest distance and the median, with every
outlier marked. The page has no external CSS, JS or network access: it needs only the PNG
files beside it (and its copy of the scene: a hard link to ``DIR/scene.html`` where the file
system has them, so a large scene is on disk once). The directory appears whole or not
at all (:func:`identification.outputs.atomic_output_dir`). matplotlib (Agg canvas, no pyplot,
so no global backend switch) is imported only when a report is written.
"""

from __future__ import annotations

import html
import logging
import math
import os
import shlex
import shutil
from pathlib import Path

import numpy as np

from ta40_pin.errors import CalibrationError
from ta40_pin.generalized_errors import ERROR_NAMES

from .outputs import OutputExistsError, atomic_output_dir
from .record import CalibrationRecord, Estimate

__all__ = [
    "ReportExistsError",
    "write_report",
    "FIGURES",
]

log = logging.getLogger(__name__)

REPORT_DIR = "report"
PAGE = "report.html"
SCENE = "scene.html"
FIGURES = {
    "histograms": "errors_histogram.png",
    "per_pose": "errors_per_pose.png",
    "estimates": "estimates.png",
    "singular_values": "singular_values.png",
}
"""The PNG files of a report, by figure."""

_BEFORE, _AFTER, _OUTLIER = "#7f7f7f", "#1f77b4", "#d62728"
PER_POSE_BARS = 2000
"""Up to this many data rows the per-row figure has a bar each; past it, bands per bin."""
PER_POSE_BINS = 500


class ReportExistsError(OutputExistsError):
    def __init__(self, path: Path):
        self.path = path
        CalibrationError.__init__(self, f"{path} already exists: pass --force to replace it")


# --- figures -------------------------------------------------------------------------------


def _figure(width_in: float, height_in: float):
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as err:
        raise CalibrationError("the HTML report needs matplotlib: pip install matplotlib") from err
    fig = Figure(figsize=(width_in, height_in), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _rms(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(values**2))) if values.size else float("nan")


def _plot_histograms(r: CalibrationRecord, path: Path) -> None:
    inliers = ~r.poses.outlier
    fig = _figure(10, 3.8)
    panels = (
        (r.poses.nominal_distance_mm[inliers], "before: nominal model, registered", _BEFORE),
        (r.poses.calibrated_distance_mm[inliers], "after: calibrated model", _AFTER),
    )
    for ax, (dist, title, color) in zip(fig.subplots(1, 2), panels):
        ax.hist(dist, bins=min(40, max(10, int(np.sqrt(dist.size)) + 1)), color=color, edgecolor="white")
        rms = _rms(dist)
        ax.axvline(rms, color="black", linestyle="--", linewidth=1.2, label=f"RMS {rms:.4g} mm")
        ax.axvline(dist.max(), color="black", linestyle=":", linewidth=1.2, label=f"max {dist.max():.4g} mm")
        ax.set_title(title)
        ax.set_xlabel("distance, model to measured point (mm)")
        ax.set_ylabel("poses (count)")
        ax.set_xlim(left=0)
        ax.legend(frameon=False)
    left_out = f"; {len(r.outliers)} outliers left out, see the table" if r.outliers else ""
    fig.suptitle(f"Position error over the {int(inliers.sum())} poses of the fit{left_out}")
    fig.savefig(path)


def _plot_per_pose(r: CalibrationRecord, path: Path) -> None:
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
            ax.bar(rows, dist, width=1.0, color=np.where(flags, _OUTLIER, color), linewidth=0)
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
    if threshold_mm is not None:
        bottom.axhline(threshold_mm, color=_OUTLIER, linestyle="--", linewidth=1,
                       label=f"outlier threshold {threshold_mm:.3g} mm (distance to the robust fit)")
    if flags.any() and (~flags).any() and after[flags].max() > 3 * after[~flags].max():
        bottom.set_yscale("log")
        bottom.set_ylabel("distance (mm, log scale)")
    for ax in (top, bottom):
        if ax.get_legend_handles_labels()[0]:
            ax.legend(frameon=False, loc="upper right", fontsize="small")
    bottom.set_xlabel("data row (1-based, data rows only)")
    bottom.set_xlim(0.5, rows[-1] + 0.5)
    fig.savefig(path)


def _binned(ax, rows: np.ndarray, dist: np.ndarray, color: str) -> None:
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


def _groups(estimates: tuple[Estimate, ...]) -> list[tuple[str, str, float, list[Estimate]]]:
    """(title, display unit, factor from the stored unit, estimates), translations first."""
    trans = [e for e in estimates if e.unit == "mm"]
    rots = [e for e in estimates if e.unit == "rad"]
    other = [e for e in estimates if e.unit not in ("mm", "rad")]
    groups = [("translations", "mm", 1.0, trans), ("rotations", "mrad", 1e3, rots)]
    groups += [(f"other ({unit})", unit, 1.0, [e for e in other if e.unit == unit])
               for unit in sorted({e.unit for e in other})]
    return [g for g in groups if g[3]]


def _plot_estimates(r: CalibrationRecord, path: Path) -> None:
    groups = _groups(r.estimates)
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
    fig.savefig(path)


NO_SINGULAR_VALUES = "no singular values (report.json lists none)"


def _plot_singular_values(r: CalibrationRecord, path: Path) -> None:
    s = np.sort(np.asarray(r.observability.singular_values, float))[::-1]
    fig = _figure(7, 3.8)
    ax = fig.subplots()
    if s.size == 0:  # draw what exists: an empty frame that says so
        ax.text(0.5, 0.5, NO_SINGULAR_VALUES, ha="center", va="center", transform=ax.transAxes)
        ax.set_axis_off()
        fig.savefig(path)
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
    fig.savefig(path)


_PLOTS = {
    "histograms": _plot_histograms,
    "per_pose": _plot_per_pose,
    "estimates": _plot_estimates,
    "singular_values": _plot_singular_values,
}


# --- the page ------------------------------------------------------------------------------

_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; color: #222;
       max-width: 1100px; margin: 2em auto; padding: 0 1em; line-height: 1.45; }
h1 { font-size: 1.6em; margin-bottom: 0.2em; }
h2 { border-bottom: 1px solid #ccc; padding-bottom: 0.2em; margin-top: 2em; }
nav a { margin-right: 1em; }
table { border-collapse: collapse; margin: 0.8em 0; font-size: 0.93em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: left; vertical-align: top; }
th { background: #f2f2f2; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
td.kept { background: #e3f4e3; } td.elim { background: #eee; color: #888; }
td.fixed { background: #fff0c8; }
img { max-width: 100%; height: auto; border: 1px solid #eee; }
iframe { width: 100%; height: 600px; border: 1px solid #ccc; }
code { background: #f4f4f4; padding: 0 0.25em; }
.note { color: #555; font-size: 0.93em; }
.warn { background: #fff4e0; border-left: 4px solid #e0a000; padding: 0.4em 0.8em; }
.bad { color: #b00; font-weight: bold; }
"""


def _e(value: object) -> str:
    return html.escape(str(value), quote=False)


def _num(value: float | None, digits: int = 4) -> str:
    if value is None:
        return "-"
    return f"{value:.{digits}g}"


class _Raw(str):
    """A table cell that is already HTML."""


def _is_number(cell: object) -> bool:
    try:
        float(str(cell))
    except ValueError:
        return False
    return True


def _table(table_id: str, headers: list[str], rows: list[list], numeric: set[int] | None = None) -> str:
    numeric = numeric or set()
    head = "".join(f"<th>{_e(h)}</th>" for h in headers)
    body = []
    for row in rows:
        cells = []
        for i, cell in enumerate(row):
            css = ' class="num"' if i in numeric and _is_number(cell) else ""
            if isinstance(cell, tuple):  # (css class, raw html)
                css, cell = f' class="{cell[0]}"', _Raw(cell[1])
            cells.append(f"<td{css}>{cell if isinstance(cell, _Raw) else _e(cell)}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return (f'<table id="{table_id}"><thead><tr>{head}</tr></thead>'
            f"<tbody>{''.join(body)}</tbody></table>")


def _figure_html(key: str, alt: str) -> str:
    return f'<p><img src="{FIGURES[key]}" alt="{html.escape(alt)}"></p>'


def _rotation_angle_deg(rotation: np.ndarray) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(rotation)) - 1) / 2))))


def _summary(r: CalibrationRecord) -> str:
    inliers = ~r.poses.outlier
    before, after = r.poses.nominal_distance_mm, r.poses.calibrated_distance_mm
    state = "yes" if r.converged else _Raw('<span class="bad">NO</span>')
    o = r.outlier_rejection
    rejection = (f"on: distance > {_num(o.threshold_mm)} mm = {_num(o.factor, 3)} × robust sigma "
                 f"{_num(o.sigma_hat_mm)} mm" if o.enabled else "off")
    t = np.asarray(r.registration.translation_mm)
    rows: list[list] = [
        ["data rows (count)", r.data.n_rows],
        ["poses in the fit (count)", r.n_poses],
        ["outliers left out (count)", len(r.outliers)],
        ["outlier rejection", rejection],
        ["identifiable parameters (count)",
         f"{len(r.identifiable)} of {len(r.identifiable) + len(r.eliminated)}"
         + (f" ({len(r.fixed)} more fixed at nominal: not observable from these poses)" if r.fixed else "")],
        ["RMS residual after (mm)", _num(r.residuals.rms_mm)],
        ["max residual after (mm)", _num(r.residuals.max_mm)],
        ["sigma = sqrt(RSS / (3N - p)) (mm)", _num(r.sigma_mm)],
        ["RMS before: nominal, registered, all data rows (mm)", _num(r.nominal_registered.rms_mm)],
        ["condition number of the scaled Jacobian (dimensionless)", _num(r.condition_number)],
        ["converged", state],
        ["iterations (count)", r.iterations],
        ["solver message", r.solver_message],
        ["instrument frame from the robot base: distance (mm)", _num(float(np.linalg.norm(t)))],
        ["instrument frame: translation x, y, z (mm)", ", ".join(f"{v:.2f}" for v in t)],
        ["instrument frame: rotation angle (deg)",
         _num(_rotation_angle_deg(np.asarray(r.registration.rotation)))],
    ]
    before_after = [
        [f"poses of the fit ({int(inliers.sum())})", _num(_rms(before[inliers])),
         _num(float(before[inliers].max())), _num(_rms(after[inliers])), _num(float(after[inliers].max()))],
        [f"all data rows ({len(before)})", _num(_rms(before)), _num(float(before.max())),
         _num(_rms(after)), _num(float(after.max()))],
    ]
    return (
        _table("summary", ["quantity (unit)", "value"], rows, {1})
        + "<p>Distance from the model to the measured point, per pose:</p>"
        + _table("before-after", ["poses (count)", "before: RMS (mm)", "before: max (mm)",
                                  "after: RMS (mm)", "after: max (mm)"], before_after, {1, 2, 3, 4})
    )


def _term(name: str, coefficient: float, eliminated: str) -> str:
    """'+1 frame1.trans_y', with a unit when it converts a rotation into a translation."""
    def kind(n: str) -> str:
        return "rad" if ".rot" in n else "mm"

    src, dst = kind(eliminated), kind(name)
    unit = "" if src == dst else f" {dst}/{src}"
    return f"{coefficient:+.4g}{unit} × {name}"


def _parameters(r: CalibrationRecord) -> str:
    estimates = {e.name: e for e in r.estimates}
    eliminated = {e.parameter for e in r.eliminated}
    fixed = set(r.fixed)
    names = list(r.identifiable) + [e.parameter for e in r.eliminated]
    frames = sorted({n.split(".", 1)[0] for n in names if "." in n},
                    key=lambda f: (len(f), f))
    grid = []
    for frame in frames:
        row: list = [frame]
        for err in ERROR_NAMES:
            name = f"{frame}.{err}"
            if name in fixed:
                row.append(("fixed", "fixed (nominal)"))
            elif name in eliminated:
                row.append(("elim", "eliminated"))
            elif name in estimates:
                factor = 1e3 if estimates[name].unit == "rad" else 1.0
                row.append(("kept num", _e(f"{estimates[name].value * factor:.4g}")))
            else:
                row.append("")
        grid.append(row)
    headers = ["frame"] + [f"{err} ({'mrad' if err.startswith('rot') else 'mm'})" for err in ERROR_NAMES]
    parts = [
        f"<p>{len(r.identifiable)} identifiable parameters (kept, estimated): "
        f"<code>{_e(', '.join(r.identifiable))}</code></p>",
        '<p class="note">Each frame carries 3 translation errors along and 3 rotation errors '
        "about its own axes. Green: estimated (value shown); grey: eliminated (the rule and "
        "where its effect goes are in the next table); yellow: fixed at nominal.</p>",
        _table("identifiable", headers, grid),
        "<h3>Eliminated parameters</h3>",
        _table("eliminated",
               ["parameter", "rule that eliminates it",
                "absorbed by, to first order (1 mm or 1 rad of it equals)"],
               [[e.parameter, e.rule,
                 "; ".join(_term(n, c, e.parameter) for n, c in e.absorbed_by)
                 or ("nothing: kept at nominal" if e.parameter in fixed
                     else "nothing: it has no effect on the measured point")]
                for e in r.eliminated]),
    ]
    return "\n".join(parts)


def _estimates(r: CalibrationRecord) -> str:
    parts = [_figure_html("estimates", "parameter estimates with ±2 std error bars")]
    for title, unit, factor, items in _groups(r.estimates):
        rows = [[e.name, _num(e.value * factor), _num(e.std * factor), _num(2 * e.std * factor),
                 _num(abs(e.value) / e.std, 3) if e.std > 0 else "-"] for e in items]
        parts.append(f"<h3>{_e(title.capitalize())} ({_e(unit)})</h3>")
        parts.append(_table(f"estimates-{unit}",
                            ["parameter", f"value ({unit})", f"std ({unit})", f"2 std ({unit})",
                             "|value| / std (dimensionless)"], rows, {1, 2, 3, 4}))
    parts.append('<p class="note">std from the covariance sigma^2 (J^T J)^-1 of the final fit.</p>')
    return "\n".join(parts)


def _observability(r: CalibrationRecord) -> str:
    s = np.sort(np.asarray(r.observability.singular_values, float))[::-1]
    o = r.observability
    rows = [[name, _num(value, 6), o.definitions.get(name, "")] for name, value in o.indices.items()]
    return "\n".join([
        _figure_html("singular_values", "singular values of the scaled identification Jacobian"),
        f'<p class="note">Singular values s_1 &ge; ... &ge; s_L of the identification Jacobian with '
        f"unit-norm columns, stacked over the m = {r.n_poses} poses of the fit, L = {s.size}"
        f"{f': {NO_SINGULAR_VALUES}' if s.size == 0 else ''}. "
        "Larger indices are better. Numbering as in DOMAIN.md; papers differ.</p>",
        _table("observability", ["index", "value (dimensionless)", "definition"], rows, {1}),
    ])


def _outliers(r: CalibrationRecord) -> str:
    if not r.outlier_rejection.enabled:
        intro = "<p>Outlier rejection was off: every data row is in the fit.</p>"
    else:
        factor = r.outlier_rejection.factor
        intro = (f"<p>Rule (report.json): {_e(r.outlier_rejection.rule)}. Here the factor is "
                 f"{_num(factor, 3)} "
                 f"and sigma_hat = {_num(r.outlier_rejection.sigma_hat_mm)} mm, so a data row more than "
                 f"{_num(r.outlier_rejection.threshold_mm)} mm from the robust fit is left out. "
                 f"{len(r.outliers)} data rows left out{':' if r.outliers else '.'}</p>")
    if not r.outliers:
        return intro
    rows = [[o.row, o.line, _num(o.distance_mm)] for o in r.outliers]
    return intro + _table("outliers", ["data row (1-based)", "file line (1-based)",
                                       "distance to the robust fit (mm)"], rows, {0, 1, 2})


def _notes(r: CalibrationRecord) -> str:
    parts = []
    if r.warnings:
        parts.append("".join(f'<p class="warn">{_e(w)}</p>' for w in r.warnings))
    else:
        parts.append("<p>No warnings.</p>")
    if r.fixed:
        parts.append(f"<p>Fixed at nominal (these poses cannot determine them): "
                     f"<code>{_e(', '.join(r.fixed))}</code></p>")
    else:
        parts.append("<p>No parameters fixed at nominal.</p>")
    return "\n".join(parts)


def _scene(calibration_dir: Path, has_scene: bool) -> str:
    if has_scene:
        return (f'<iframe src="{SCENE}" title="3D scene of the calibration"></iframe>'
                f'<p class="note">A copy of <code>{_e(calibration_dir / SCENE)}</code> made with this '
                f'report; <a href="{SCENE}">open it on its own</a>.</p>')
    d = shlex.quote(str(calibration_dir))
    return (f"<p>No 3D scene: <code>{_e(calibration_dir / SCENE)}</code> does not exist. Make it with "
            f"<code>{_e(f'ta40-calib view {d} --no-serve')}</code>, then re-make this report with "
            f"<code>{_e(f'ta40-calib report {d} --force')}</code>.</p>")


_SECTIONS = [
    ("summary", "Summary"),
    ("errors", "Position errors"),
    ("estimates", "Estimates"),
    ("parameters", "Identifiable set"),
    ("observability", "Observability"),
    ("outlier-section", "Outliers"),
    ("notes", "Warnings and fixed parameters"),
    ("scene", "3D scene"),
]


def _page(r: CalibrationRecord, calibration_dir: Path, has_scene: bool) -> str:
    body = {
        "summary": _summary(r),
        "errors": "\n".join([
            _figure_html("histograms", "histograms of the position errors before and after"),
            _figure_html("per_pose", "position error per data row before and after"),
            '<p class="note">Before: the nominal model, best-fit registered to the measurements '
            "(all data rows). After: the calibrated model. Outliers in red.</p>",
        ]),
        "estimates": _estimates(r),
        "parameters": _parameters(r),
        "observability": _observability(r),
        "outlier-section": _outliers(r),
        "notes": _notes(r),
        "scene": _scene(calibration_dir, has_scene),
    }
    title = f"Calibration of {Path(r.robot.urdf).name} ({r.robot.tool_frame})"
    nav = " ".join(f'<a href="#{key}">{_e(name)}</a>' for key, name in _SECTIONS)
    sections = "\n".join(f'<section id="{key}"><h2>{_e(name)}</h2>\n{body[key]}\n</section>'
                         for key, name in _SECTIONS)
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{_e(title)}</title>
<style>{_CSS}</style>
</head>
<body>
<h1>{_e(title)}</h1>
<p class="note">Robot <code>{_e(r.robot.urdf)}</code>, joints {_e(', '.join(r.robot.joints))}; data
<code>{_e(r.data.file)}</code>; {_e(r.measurement.kind)} measurement. From
<code>{_e(r.source)}</code>. Lengths in mm, angles in mrad unless stated.</p>
<nav>{nav}</nav>
{sections}
</body>
</html>
"""


def _link_or_copy(source: Path, target: Path) -> None:
    """A hard link (the scene, which can be large, is then on disk once), else a copy."""
    try:
        os.link(source, target)
    except OSError:
        shutil.copyfile(source, target)


def write_report(calibration_dir: str | Path, force: bool = False) -> Path:
    """Write ``calibration_dir/report/`` (report.html and its PNGs); return the page's path.

    An existing report directory is refused unless ``force``; on any error nothing is
    left behind (and a replaced report stays as it was).
    """
    calibration_dir = Path(calibration_dir)
    out = calibration_dir / REPORT_DIR
    if out.exists() and not force:
        raise ReportExistsError(out)
    report = CalibrationRecord.read(calibration_dir)
    scene = calibration_dir / SCENE
    has_scene = scene.is_file()
    with atomic_output_dir(out, force=True) as tmp:
        for key, plot in _PLOTS.items():
            log.info("report: figure %s", FIGURES[key])
            plot(report, tmp / FIGURES[key])
        if has_scene:
            _link_or_copy(scene, tmp / SCENE)
        (tmp / PAGE).write_text(_page(report, calibration_dir, has_scene), encoding="utf-8")
    return out / PAGE
