"""A calibration report for people: one HTML page and its PNG figures, from report.json and
poses.csv.

    page = write_report("out")       # out/report/report.html, out/report/*.png

The page shows the position errors before (nominal model, best-fit registered) and after
calibration, per pose and as histograms; the estimates with +-2 std error bars (mm and
mrad); which parameters were kept, which were eliminated, by which rule and into what;
the observability of the pose set (singular values of the column-scaled identification
Jacobian, indices O1..O5); outliers, warnings, fixed parameters; and the 3D scene
``DIR/scene.html`` if ``ta40-calib view DIR --no-serve`` has written one.

Everything comes from ``DIR/report.json`` (:func:`identification.workflow.calibration_report`)
and the per-pose side file it names, ``DIR/poses.csv`` (:mod:`identification.pose_table`),
parsed first into a :class:`ReportData`; only per-pose distances and their RMS are computed
here, from the stored poses. Past 2,000 data rows the per-row figure shows, per bin of
rows, the band from the smallest to the largest distance and the median, with every
outlier marked. The page has no external CSS, JS or network access: it needs only the PNG
files beside it (and its copy of the scene: a hard link to ``DIR/scene.html`` where the file
system has them, so a large scene is on disk once). The directory appears whole or not
at all (:func:`identification.outputs.atomic_output_dir`). matplotlib (Agg canvas, no pyplot,
so no global backend switch) is imported only when a report is written.
"""

from __future__ import annotations

import html
import json
import logging
import math
import os
import shlex
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ta40_pin.errors import CalibrationError
from ta40_pin.generalized_errors import ERROR_NAMES

from .outputs import OutputExistsError, atomic_output_dir
from .pose_table import read_pose_table
from .redundancy import Elimination
from .workflow import Outlier

__all__ = [
    "Estimate",
    "ReportData",
    "ReportFileError",
    "ReportExistsError",
    "read_report",
    "read_tool_frame",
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


class ReportFileError(CalibrationError):
    """A report.json that lacks a key the page needs, or holds the wrong kind of value."""

    def __init__(self, path: Path, key: str, reason: str):
        self.path, self.key, self.reason = path, key, reason
        super().__init__(
            f"{path}: key {key!r} {reason}; re-run ta40-calib calibrate to write a complete report.json"
        )


class ReportExistsError(OutputExistsError):
    def __init__(self, path: Path):
        self.path = path
        CalibrationError.__init__(self, f"{path} already exists: pass --force to replace it")


@dataclass(frozen=True)
class Estimate:
    name: str
    value: float
    std: float
    unit: str
    """"mm" or "rad", as in report.json."""


@dataclass(frozen=True, eq=False)
class ReportData:
    """What the page shows, read from one report.json (lengths mm, angles rad)."""

    source: Path
    robot_urdf: str
    tool_frame: str
    joints: tuple[str, ...]
    data_file: str
    n_rows: int
    measurement: str
    n_poses: int
    identifiable: tuple[str, ...]
    eliminated: tuple[Elimination, ...]
    estimates: tuple[Estimate, ...]
    fixed: tuple[str, ...]
    warnings: tuple[str, ...]
    outliers: tuple[Outlier, ...]
    rejection_enabled: bool
    sigma_hat_mm: float | None
    threshold_mm: float | None
    rejection_rule: str
    rms_residual_mm: float
    max_residual_mm: float
    sigma_mm: float
    nominal_registered_rms_mm: float
    condition_number: float
    iterations: int
    converged: bool
    solver_message: str
    registration_rotation: np.ndarray
    """(3, 3), instrument <- robot base."""
    registration_translation_mm: np.ndarray
    singular_values: np.ndarray
    indices: dict[str, float]
    index_definitions: dict[str, str]
    measured_mm: np.ndarray
    """(N, 3), every data row, instrument frame."""
    calibrated_mm: np.ndarray
    nominal_registered_mm: np.ndarray
    outlier_flags: np.ndarray
    """(N,) bool: left out of the fit."""

    @property
    def distances_before_mm(self) -> np.ndarray:
        """Per data row: nominal model (registered) to measured point."""
        return np.linalg.norm(self.nominal_registered_mm - self.measured_mm, axis=1)

    @property
    def distances_after_mm(self) -> np.ndarray:
        """Per data row: calibrated model to measured point."""
        return np.linalg.norm(self.calibrated_mm - self.measured_mm, axis=1)


class _Fields:
    """Typed access to a parsed report.json; every failure names the file and the key."""

    def __init__(self, path: Path, root: Any):
        self.path, self.root = path, root

    def get(self, key: str, node: Any = None, prefix: str = "") -> Any:
        node = self.root if node is None else node
        for part in key.split("."):
            if not isinstance(node, dict) or part not in node:
                raise ReportFileError(self.path, prefix + key, "is missing")
            node = node[part]
        return node

    def fail(self, key: str, reason: str) -> ReportFileError:
        return ReportFileError(self.path, key, reason)

    def number(self, key: str, node: Any = None, prefix: str = "") -> float:
        value = self.get(key, node, prefix)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(prefix + key, f"must be a number, not {value!r}")
        return float(value)

    def optional_number(self, key: str) -> float | None:
        """A number, or None where report.json holds null (say, outlier rejection off)."""
        return None if self.get(key) is None else self.number(key)

    def integer(self, key: str, node: Any = None, prefix: str = "") -> int:
        value = self.get(key, node, prefix)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(prefix + key, f"must be an integer, not {value!r}")
        return value

    def text(self, key: str, node: Any = None, prefix: str = "") -> str:
        value = self.get(key, node, prefix)
        if not isinstance(value, str):
            raise self.fail(prefix + key, f"must be a string, not {value!r}")
        return value

    def flag(self, key: str) -> bool:
        value = self.get(key)
        if not isinstance(value, bool):
            raise self.fail(key, f"must be true or false, not {value!r}")
        return value

    def items(self, key: str) -> list:
        value = self.get(key)
        if not isinstance(value, list):
            raise self.fail(key, "must be a list")
        return value

    def texts(self, key: str) -> tuple[str, ...]:
        values = self.items(key)
        if not all(isinstance(v, str) for v in values):
            raise self.fail(key, "must be a list of strings")
        return tuple(values)

    def array(self, key: str, shape: tuple[int | None, ...], dtype: type = float) -> np.ndarray:
        try:
            values: np.ndarray = np.asarray(self.get(key), dtype=dtype)
        except (TypeError, ValueError) as err:
            raise self.fail(key, f"must be an array of {dtype.__name__} values") from err
        if values.ndim != len(shape) or any(n is not None and n != m for n, m in zip(shape, values.shape)):
            want = "(" + ", ".join("N" if n is None else str(n) for n in shape) + ")"
            raise self.fail(key, f"must have shape {want}, got {values.shape}")
        if dtype is float and not np.isfinite(values).all():
            raise self.fail(key, "holds a NaN or infinite value")
        return values


def _load(calibration_dir: str | Path) -> _Fields:
    """``calibration_dir/report.json`` parsed: a JSON object, or a :class:`CalibrationError`."""
    path = Path(calibration_dir) / "report.json"
    if not path.is_file():
        raise CalibrationError(
            f"{path} not found: make it with ta40-calib calibrate DATA.csv --out {calibration_dir}"
        )
    try:
        root = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as err:
        raise CalibrationError(f"{path}: cannot be read ({err})") from err
    except json.JSONDecodeError as err:
        raise CalibrationError(f"{path}, line {err.lineno}: not valid JSON ({err.msg})") from err
    if not isinstance(root, dict):
        raise CalibrationError(f"{path}: must hold a JSON object")
    return _Fields(path, root)


def read_tool_frame(calibration_dir: str | Path) -> str:
    """Only the tool frame of ``calibration_dir/report.json``, checked as :func:`read_report`
    checks it (``validate`` needs no more, and not the per-pose file)."""
    return _load(calibration_dir).text("robot.tool_frame")


def read_report(calibration_dir: str | Path) -> ReportData:
    """Parse ``calibration_dir/report.json``; a missing file or key is a :class:`CalibrationError`."""
    f = _load(calibration_dir)
    path = f.path

    eliminated = []
    for i, entry in enumerate(f.items("eliminated")):
        at = f"eliminated[{i}]."
        absorbed = f.get("absorbed_by", entry, at)
        if not isinstance(absorbed, list):
            raise f.fail(at + "absorbed_by", "must be a list")
        terms = tuple(
            (f.text("parameter", term, f"{at}absorbed_by[{j}]."),
             f.number("coefficient", term, f"{at}absorbed_by[{j}]."))
            for j, term in enumerate(absorbed)
        )
        eliminated.append(Elimination(f.text("parameter", entry, at), f.text("rule", entry, at), terms))

    estimates_node = f.get("estimates")
    if not isinstance(estimates_node, dict):
        raise f.fail("estimates", "must be an object: name -> {value, std, unit}")
    estimates = tuple(
        Estimate(name, f.number("value", e, f"estimates.{name}."),
                 f.number("std", e, f"estimates.{name}."), f.text("unit", e, f"estimates.{name}."))
        for name, e in estimates_node.items()
    )
    outliers = tuple(
        Outlier(f.integer("row", o, f"outliers[{i}]."), f.integer("line", o, f"outliers[{i}]."),
                f.number("distance_mm", o, f"outliers[{i}]."))
        for i, o in enumerate(f.items("outliers"))
    )

    indices_node = f.get("observability.indices")
    definitions_node = f.get("observability.definitions")
    if not isinstance(indices_node, dict) or not isinstance(definitions_node, dict):
        raise f.fail("observability.indices", "and observability.definitions must be objects")
    indices = {name: f.number(name, indices_node, "observability.indices.") for name in indices_node}
    definitions = {name: f.text(name, definitions_node, "observability.definitions.") for name in indices}

    joints = f.texts("robot.joints")
    poses_file = f.text("poses.file")
    if Path(poses_file).name != poses_file:
        raise f.fail("poses.file", f"must name a file beside report.json, not {poses_file!r}")
    poses = read_pose_table(path.parent / poses_file, len(joints))
    report = ReportData(
        source=path,
        robot_urdf=f.text("robot.urdf"),
        tool_frame=f.text("robot.tool_frame"),
        joints=joints,
        data_file=f.text("data.file"),
        n_rows=f.integer("data.n_rows"),
        measurement=f.text("measurement"),
        n_poses=f.integer("n_poses"),
        identifiable=f.texts("identifiable_parameters"),
        eliminated=tuple(eliminated),
        estimates=estimates,
        fixed=f.texts("fixed_parameters"),
        warnings=f.texts("warnings"),
        outliers=outliers,
        rejection_enabled=f.flag("outlier_rejection.enabled"),
        sigma_hat_mm=f.optional_number("outlier_rejection.sigma_hat_mm"),
        threshold_mm=f.optional_number("outlier_rejection.threshold_mm"),
        rejection_rule=f.text("outlier_rejection.rule"),
        rms_residual_mm=f.number("rms_residual_mm"),
        max_residual_mm=f.number("max_residual_mm"),
        sigma_mm=f.number("sigma_mm"),
        nominal_registered_rms_mm=f.number("nominal_registered_rms_mm"),
        condition_number=f.number("condition_number"),
        iterations=f.integer("iterations"),
        converged=f.flag("converged"),
        solver_message=f.text("solver_message"),
        registration_rotation=f.array("registration.rotation", (3, 3)),
        registration_translation_mm=f.array("registration.translation_mm", (3,)),
        singular_values=f.array("observability.singular_values", (None,)),
        indices=indices,
        index_definitions=definitions,
        measured_mm=poses.measured_mm,
        calibrated_mm=poses.calibrated_mm,
        nominal_registered_mm=poses.nominal_registered_mm,
        outlier_flags=poses.outlier,
    )
    if report.n_rows != len(poses):
        raise f.fail("data.n_rows", f"is {report.n_rows}, but {poses_file} holds {len(poses)} rows")
    flagged = {int(i) + 1 for i in np.flatnonzero(report.outlier_flags)}
    if flagged != {o.row for o in outliers}:
        raise f.fail("outliers", f"does not list the rows {poses_file} flags as outliers")
    return report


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


def _plot_histograms(r: ReportData, path: Path) -> None:
    inliers = ~r.outlier_flags
    fig = _figure(10, 3.8)
    panels = (
        (r.distances_before_mm[inliers], "before: nominal model, registered", _BEFORE),
        (r.distances_after_mm[inliers], "after: calibrated model", _AFTER),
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


def _plot_per_pose(r: ReportData, path: Path) -> None:
    rows = np.arange(1, len(r.measured_mm) + 1)
    flags = r.outlier_flags
    fig = _figure(10, 5.2)
    top, bottom = fig.subplots(2, 1, sharex=True)
    panels = (
        (top, r.distances_before_mm, "before: nominal model, registered", _BEFORE),
        (bottom, r.distances_after_mm, "after: calibrated model", _AFTER),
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
    after = r.distances_after_mm
    if r.threshold_mm is not None:
        bottom.axhline(r.threshold_mm, color=_OUTLIER, linestyle="--", linewidth=1,
                       label=f"outlier threshold {r.threshold_mm:.3g} mm (distance to the robust fit)")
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


def _plot_estimates(r: ReportData, path: Path) -> None:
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


def _plot_singular_values(r: ReportData, path: Path) -> None:
    s = np.sort(r.singular_values)[::-1]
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


def _summary(r: ReportData) -> str:
    inliers = ~r.outlier_flags
    before, after = r.distances_before_mm, r.distances_after_mm
    state = "yes" if r.converged else _Raw('<span class="bad">NO</span>')
    rejection = (f"on: distance > {_num(r.threshold_mm)} mm = "
                 f"{_num((r.threshold_mm or 0) / (r.sigma_hat_mm or 1), 3)} × robust sigma "
                 f"{_num(r.sigma_hat_mm)} mm" if r.rejection_enabled else "off")
    t = r.registration_translation_mm
    rows: list[list] = [
        ["data rows (count)", r.n_rows],
        ["poses in the fit (count)", r.n_poses],
        ["outliers left out (count)", len(r.outliers)],
        ["outlier rejection", rejection],
        ["identifiable parameters (count)",
         f"{len(r.identifiable)} of {len(r.identifiable) + len(r.eliminated)}"
         + (f" ({len(r.fixed)} more fixed at nominal: not observable from these poses)" if r.fixed else "")],
        ["RMS residual after (mm)", _num(r.rms_residual_mm)],
        ["max residual after (mm)", _num(r.max_residual_mm)],
        ["sigma = sqrt(RSS / (3N - p)) (mm)", _num(r.sigma_mm)],
        ["RMS before: nominal, registered, all data rows (mm)", _num(r.nominal_registered_rms_mm)],
        ["condition number of the scaled Jacobian (dimensionless)", _num(r.condition_number)],
        ["converged", state],
        ["iterations (count)", r.iterations],
        ["solver message", r.solver_message],
        ["instrument frame from the robot base: distance (mm)", _num(float(np.linalg.norm(t)))],
        ["instrument frame: translation x, y, z (mm)", ", ".join(f"{v:.2f}" for v in t)],
        ["instrument frame: rotation angle (deg)", _num(_rotation_angle_deg(r.registration_rotation))],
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


def _parameters(r: ReportData) -> str:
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


def _estimates(r: ReportData) -> str:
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


def _observability(r: ReportData) -> str:
    s = np.sort(r.singular_values)[::-1]
    rows = [[name, _num(value, 6), r.index_definitions.get(name, "")] for name, value in r.indices.items()]
    return "\n".join([
        _figure_html("singular_values", "singular values of the scaled identification Jacobian"),
        f'<p class="note">Singular values s_1 &ge; ... &ge; s_L of the identification Jacobian with '
        f"unit-norm columns, stacked over the m = {r.n_poses} poses of the fit, L = {s.size}"
        f"{f': {NO_SINGULAR_VALUES}' if s.size == 0 else ''}. "
        "Larger indices are better. Numbering as in DOMAIN.md; papers differ.</p>",
        _table("observability", ["index", "value (dimensionless)", "definition"], rows, {1}),
    ])


def _outliers(r: ReportData) -> str:
    if not r.rejection_enabled:
        intro = "<p>Outlier rejection was off: every data row is in the fit.</p>"
    else:
        factor = (r.threshold_mm or 0.0) / r.sigma_hat_mm if r.sigma_hat_mm else float("nan")
        intro = (f"<p>Rule (report.json): {_e(r.rejection_rule)}. Here the factor is {_num(factor, 3)} "
                 f"and sigma_hat = {_num(r.sigma_hat_mm)} mm, so a data row more than "
                 f"{_num(r.threshold_mm)} mm from the robust fit is left out. "
                 f"{len(r.outliers)} data rows left out{':' if r.outliers else '.'}</p>")
    if not r.outliers:
        return intro
    rows = [[o.row, o.line, _num(o.distance_mm)] for o in r.outliers]
    return intro + _table("outliers", ["data row (1-based)", "file line (1-based)",
                                       "distance to the robust fit (mm)"], rows, {0, 1, 2})


def _notes(r: ReportData) -> str:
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


def _page(r: ReportData, calibration_dir: Path, has_scene: bool) -> str:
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
    title = f"Calibration of {Path(r.robot_urdf).name} ({r.tool_frame})"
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
<p class="note">Robot <code>{_e(r.robot_urdf)}</code>, joints {_e(', '.join(r.joints))}; data
<code>{_e(r.data_file)}</code>; {_e(r.measurement)} measurement. From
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
    report = read_report(calibration_dir)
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
