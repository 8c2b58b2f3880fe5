"""The report's HTML page: a Jinja2 template (``templates/report.html.j2``) filled from a
calibration record.

Every value reaches the page through the template, which escapes it (``autoescape``): a
URDF path, a data file name or a warning shows as the text it is, whatever characters it
holds. This module prepares the values (numbers formatted, tables as rows of
:class:`Cell`); the markup is the template's. The page needs no network: its CSS is in the
template, the figures and the scene are files beside it.
"""

from __future__ import annotations

import html
import math
import shlex
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from jinja2 import Environment, PackageLoader, StrictUndefined
from markupsafe import Markup
from numpy.typing import NDArray

from ta40_pin.errors import CalibrationError
from ta40_pin.generalized_errors import ERROR_NAMES

from ..metrics import rms
from ..parameters import ParameterLayout, geometric_layout
from ..record import CalibrationRecord
from .figures import FIGURES, HISTORY_FIGURE, NO_SINGULAR_VALUES, estimate_groups
from .trend import HistoryTrend

__all__ = ["HISTORY_SECTION", "SCENE", "SECTIONS", "Cell", "Table", "render_page"]

SCENE = "scene.html"
SECTIONS = (
    ("summary", "Summary"),
    ("model", "Error model"),
    ("errors", "Position errors"),
    ("estimates", "Estimates"),
    ("parameters", "Identifiable set"),
    ("observability", "Observability"),
    ("accuracy", "Expected accuracy"),
    ("iso9283", "ISO 9283 test poses"),
    ("outlier-section", "Outliers"),
    ("notes", "Warnings and fixed parameters"),
    ("scene", "3D scene"),
)
"""The page's sections, in order: (id, heading); a report given a history adds
:data:`HISTORY_SECTION` before the scene."""
HISTORY_SECTION = ("history", "Calibration history")


@dataclass(frozen=True)
class Cell:
    text: str
    css: str = ""
    """CSS class of the cell: ``num`` (right-aligned number), ``kept``, ``elim``, ``fixed``, ``bad``."""


@dataclass(frozen=True)
class Table:
    id: str
    headers: tuple[str, ...]
    rows: tuple[tuple[Cell, ...], ...]


def _escape_text(value: object) -> Markup:
    """Every value the template prints, escaped for HTML text and double-quoted attributes
    (&, <, >, "); an apostrophe stays as written (every attribute of the template is in
    double quotes). Markup (a macro's output) is already HTML."""
    if isinstance(value, Markup):
        return value
    return Markup(html.escape("" if value is None else str(value), quote=False).replace('"', "&#34;"))


_ENVIRONMENT = Environment(
    loader=PackageLoader("identification.report", "templates"),
    autoescape=True,
    finalize=_escape_text,
    undefined=StrictUndefined,
    trim_blocks=True,
    lstrip_blocks=True,
    keep_trailing_newline=True,
)


def _num(value: float | None, digits: int = 4) -> str:
    """``value`` to ``digits``; '-' for none, or NaN (not determined: an infinite variance
    through a Jacobian's zero); 'inf' stays (a std that is infinite)."""
    return "-" if value is None or np.isnan(value) else f"{value:.{digits}g}"


def _mm(value: float) -> str:
    """A coordinate in mm to a tenth: '1000.0', not '1e+03' (never '-0.0')."""
    return f"{round(float(value), 1) + 0.0:.1f}"


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _table(table_id: str, headers: list[str], rows: list[list], numeric: set[int] | None = None) -> Table:
    """A table; a value in a ``numeric`` column that reads as a number is right-aligned."""
    numeric = numeric or set()

    def cell(i: int, value: object) -> Cell:
        if isinstance(value, Cell):
            return value
        text = str(value)
        return Cell(text, "num" if i in numeric and _is_number(text) else "")

    cells = tuple(tuple(cell(i, v) for i, v in enumerate(row)) for row in rows)
    return Table(table_id, tuple(headers), cells)


def _rotation_angle_deg(rotation: NDArray[np.float64]) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(rotation)) - 1) / 2))))


def _summary(r: CalibrationRecord) -> dict:
    poses, rejection = r.poses, r.outlier_rejection
    inliers = ~poses.outlier
    before, after = poses.nominal_distance_mm, poses.calibrated_distance_mm
    t = np.asarray(r.registration.translation_mm)
    unit = r.measurement.distance_unit  # "mm", or "sigma": multiples of the stated noise
    on = (f"on: distance > {_num(rejection.threshold_mm)} {unit} = {_num(rejection.factor, 3)} × robust "
          f"sigma {_num(rejection.sigma_hat_mm)} {unit}")
    position = "" if r.measurement.position_only else "position "  # a pose's rows also hold rad
    sigma = ("sigma = sqrt(RSS / (3N - p)) (mm)" if unit == "mm"
             else "pixel noise: the fit's noise scale × the stated pixel noise (px)" if r.sigma_unit == "px"
             else "position noise: the fit's noise scale × the stated position noise (mm)")
    rows: list[list] = [
        ["data rows (count)", r.data.n_rows],
        ["poses in the fit (count)", r.n_poses],
        ["outliers left out (count)", len(r.outliers)],
        ["outlier rejection", on if rejection.enabled else "off"],
        ["identifiable parameters (count)",
         f"{len(r.identifiable)} of {len(r.identifiable) + len(r.eliminated)}"
         + (f" ({len(r.fixed)} more fixed at nominal: not observable from these poses)" if r.fixed else "")],
        [f"RMS {position}residual after (mm)", _num(r.residuals.rms_mm)],
        [f"max {position}residual after (mm)", _num(r.residuals.max_mm)],
        [sigma, _num(r.sigma)],
        [f"RMS {position}residual before: nominal, registered, all data rows (mm)"
         if position else "RMS before: nominal, registered, all data rows (mm)",
         _num(r.nominal_registered.rms_mm)],
        ["condition number of the scaled Jacobian (dimensionless)", _num(r.condition_number)],
        ["converged", "yes" if r.converged else Cell("NO", "bad")],
        ["started from", _initial_text(r)],
        ["iterations (count)", r.iterations],
        ["solver message", r.solver_message],
        ["instrument frame from the robot base: distance (mm)", _num(float(np.linalg.norm(t)))],
        ["instrument frame: translation x, y, z (mm)", ", ".join(f"{v:.2f}" for v in t)],
        ["instrument frame: rotation angle (deg)",
         _num(_rotation_angle_deg(np.asarray(r.registration.rotation)))],
    ]
    rows += [[f"stated noise: {name}", _num(value)] for name, value in r.measurement.noise.items()]
    before_after = [
        [f"poses of the fit ({int(inliers.sum())})", _num(rms(before[inliers])),
         _num(float(before[inliers].max())), _num(rms(after[inliers])), _num(float(after[inliers].max()))],
        [f"all data rows ({len(before)})", _num(rms(before)), _num(float(before.max())),
         _num(rms(after)), _num(float(after.max()))],
    ]
    return {
        "table": _table("summary", ["quantity (unit)", "value"], rows, {1}),
        "before_after": _table("before-after", ["poses (count)", "before: RMS (mm)", "before: max (mm)",
                                                "after: RMS (mm)", "after: max (mm)"], before_after,
                               {1, 2, 3, 4}),
    }


def _term(layout: ParameterLayout, name: str, coefficient: float, eliminated: str) -> str:
    """'+1 frame1.trans_y', with a unit when it converts a rotation into a translation."""
    src, dst = layout[eliminated].unit, layout[name].unit
    unit = "" if src == dst else f" {dst}/{src}"
    return f"{coefficient:+.4g}{unit} × {name}"


def _parameters(r: CalibrationRecord) -> dict:
    estimates = {e.name: e for e in r.estimates}
    eliminated = {e.parameter for e in r.eliminated}
    fixed = set(r.fixed)
    names = list(r.identifiable) + [e.parameter for e in r.eliminated]
    frames = sorted({n.split(".", 1)[0] for n in names if n.startswith("frame") and "." in n},
                    key=lambda f: (len(f), f))  # joint terms are in the model section
    grid = []
    for frame in frames:
        row: list = [frame]
        for err in ERROR_NAMES:
            name = f"{frame}.{err}"
            if name in fixed:
                row.append(Cell("fixed (nominal)", "fixed"))
            elif name in eliminated:
                row.append(Cell("eliminated", "elim"))
            elif name in estimates:
                factor = 1e3 if estimates[name].unit == "rad" else 1.0
                row.append(Cell(f"{estimates[name].value * factor:.4g}", "kept num"))
            else:
                row.append("")
        grid.append(row)
    layout = geometric_layout(len(r.robot.joints) + 1)
    headers = ["frame"] + [f"{err} ({'mrad' if layout[f'frame0.{err}'].unit == 'rad' else 'mm'})"
                           for err in ERROR_NAMES]
    absorbed = [[e.parameter, e.rule,
                 "; ".join(_term(layout, n, c, e.parameter) for n, c in e.absorbed_by)
                 or ("nothing: kept at nominal" if e.parameter in fixed
                     else "nothing: it has no effect on the measured point")]
                for e in r.eliminated]
    return {
        "identifiable": ", ".join(r.identifiable),
        "grid": _table("identifiable", headers, grid),
        "eliminated": _table("eliminated", ["parameter", "rule that eliminates it", "absorbed by, to first "
                                            "order (1 mm or 1 rad of it equals)"], absorbed),
    }


def _estimates(r: CalibrationRecord) -> list[dict]:
    groups = []
    for title, unit, factor, items in estimate_groups(r.estimates):
        rows = [[e.name, _num(e.value * factor), _num(e.std * factor), _num(2 * e.std * factor),
                 _num(abs(e.value) / e.std, 3) if e.std > 0 else "-"] for e in items]
        groups.append({"title": f"{title[0].upper()}{title[1:]} ({unit})", "table": _table(
            f"estimates-{unit}", ["parameter", f"value ({unit})", f"std ({unit})", f"2 std ({unit})",
                                  "|value| / std (dimensionless)"], rows, {1, 2, 3, 4})})
    if r.instrument:  # reflector offsets (mm, tool frame) or planes (rad, mm), estimated with the arm
        rows = [[e.name, e.unit, _num(e.value), _num(e.std), _num(2 * e.std)] for e in r.instrument]
        groups.append({"title": "Instrument parameters, estimated with the arm (reflector offsets in the "
                                "tool frame; plane normals as small rotations of their reference, distances)",
                       "table": _table("estimates-instrument", ["parameter", "unit", "value", "std",
                                                                "2 std"], rows, {2, 3, 4})})
    return groups


def _observability(r: CalibrationRecord) -> dict:
    o = r.observability
    rows = [[name, _num(value, 6), o.definitions.get(name, "")] for name, value in o.indices.items()]
    return {
        "n_values": len(o.singular_values),
        "none": NO_SINGULAR_VALUES if not o.singular_values else "",
        "table": _table("observability", ["index", "value (dimensionless)", "definition"], rows, {1}),
    }


def _initial_text(r: CalibrationRecord) -> str:
    i = r.initial
    if i.kind == "nominal":
        return "the nominal arm, registered on the data"
    without = f"; {', '.join(i.without_circle)} without a usable circle" if i.without_circle else ""
    return (f"circle point analysis of {i.circles} (axes of {', '.join(i.joints)}{without}; "
            f"RMS {_num(i.circle_rms_mm)} mm on its points, {_num(i.data_rms_mm)} mm on the data where the "
            f"registered nominal arm is {_num(i.nominal_rms_mm)} mm away)")


def _model(r: CalibrationRecord) -> dict:
    """The model fitted, its joint terms, and every candidate's cross-validation."""
    m = r.model
    terms = [_term_text(t) for t in m.terms]
    rows = []
    for c in m.candidates:
        mark = Cell("chosen", "kept") if c.name == m.name else Cell(c.skipped and "skipped" or "")
        rows.append([c.name, c.n_parameters, _num(c.cv_rms), _num(c.cv_se), mark,
                     c.skipped or ""])
    table = None if not rows else _table(
        "model-candidates", ["model", "identified parameters", f"CV RMS ({m.unit})",
                             f"standard error ({m.unit})", "status", "why skipped"], rows, {1, 2, 3})
    return {"name": m.name, "requested": m.requested, "terms": terms, "table": table, "folds": m.folds,
            "seed": m.seed, "reason": m.reason, "rule": m.rule}


def _term_text(term: Mapping[str, object]) -> str:
    if term.get("kind") == "harmonics":
        return f"harmonics of each revolute joint's angle, orders 1 to {term.get('order')} (rad)"
    payload = term.get("payload")
    source = ("the URDF's inertias" if term.get("masses") == "urdf"
              else "point masses at the link origins (lumped, 1 kg each unless given)")
    mass = payload.get("mass_kg", 0.0) if isinstance(payload, dict) else 0.0
    what = "one compliance per joint against its gravity torque (rad/Nm)"
    if term.get("kind") == "generalized":
        what = "each frame's 6 errors linear in the wrench it carries (Meggiolaro's generalized compliance)"
    return f"{what}, masses from {source}; payload {mass:g} kg unless the data give payload_kg"


def _outliers(r: CalibrationRecord) -> Table | None:
    if not r.outliers:
        return None
    rows = [[o.row, o.line, _num(o.distance_mm)] for o in r.outliers]
    headers = ["data row (1-based)", "file line (1-based)",
               f"distance to the robust fit ({r.measurement.distance_unit})"]
    return _table("outliers", headers, rows, {0, 1, 2})


def _accuracy(r: CalibrationRecord) -> dict:
    """The Cramer-Rao prediction from the identified covariance (identification.accuracy)."""
    from ..accuracy import record_prediction

    try:
        p, where = record_prediction(r)
    except CalibrationError:  # an instrument with parameters of its own, a weighted point
        return {"rms": "-", "p95": "-", "bound": "-", "measured": None, "where": "", "n": 0}
    measured = (None if p.heldout_measured_rms_mm is None
                else {"rms": _num(p.heldout_measured_rms_mm), "p95": _num(p.measured_p95_mm)})
    return {"rms": _num(p.rms_mm), "p95": _num(p.p95_mm), "bound": _num(p.rms_bound95_mm),
            "measured": measured, "where": where, "n": len(p.per_pose_rms_mm)}


def _iso9283(r: CalibrationRecord) -> dict:
    """P1..P5 of the largest reachable cube and the AP the record predicts there."""
    from ..iso9283 import predicted_iso9283

    try:
        cube, poses = predicted_iso9283(r)
    except CalibrationError as err:
        return {"error": str(err), "table": None, "cube": None}
    rows = [[p.name, *(_mm(v) for v in p.target_mm), _num(p.ap_before_mm), _num(p.ap_after_mm)]
            for p in poses]
    table = _table("iso9283", ["pose", "x (mm)", "y (mm)", "z (mm)", "AP before (mm)", "AP after (mm)"],
                   rows, numeric={1, 2, 3, 4, 5})
    return {"error": None, "table": table,
            "cube": f"centre {', '.join(_mm(v) for v in cube.centre_mm)} mm (robot base frame), "
                    f"side {_mm(cube.side_mm)} mm"}


def _scene(scene: Path | None, calibration_dir: Path | None) -> dict:
    """The scene section: the embedded copy of ``scene``, else how to make one."""
    if scene is not None or calibration_dir is None:
        return {"copy_of": None if scene is None else str(scene), "view": None, "report": None}
    d = shlex.quote(str(calibration_dir))
    return {"copy_of": str(calibration_dir / SCENE), "view": f"ta40-calib view {d} --no-serve",
            "report": f"ta40-calib report {d} --force"}


def _history(trend: HistoryTrend | None) -> dict | None:
    """The history section: the robot's calibrations, and the drift between consecutive ones
    in the numbers and formats of ``ta40-calib history --diff``."""
    if trend is None:
        return None
    listed = [[e.id, e.created, e.model, e.poses, _num(e.heldout_rms_mm), f"{e.residual_rms_mm:.4f}",
               Cell("this report", "kept") if e.id == trend.current else ""] for e in trend.entries]
    drifts = [[f"{d.a.id} -> {d.b.id}", f"{d.change_rms_mm:.4f}", f"{d.change_max_mm:.4f}",
               f"{d.uncertainty_mm:.4f}", f"{d.chi2:.3g} ({d.dof})", f"{d.p_value:.3g}",
               Cell(d.verdict, "bad" if d.verdict == "drifted" else "")] for d in trend.drifts]
    return {
        "database": trend.database, "robot": trend.robot, "tolerance": f"{trend.tolerance_mm:g}",
        "entries": _table("history-entries", ["history id", "created (UTC)", "model", "poses (count)",
                                              "held-out RMS (mm)", "residual RMS (mm)", ""], listed,
                          {0, 3, 4, 5}),
        "drifts": None if not drifts else _table(
            "history-drifts", ["calibrations (A -> B)", "tool-position change, RMS (mm)", "max (mm)",
                               "uncertainty u, 1 sigma (mm)", "chi-square (degrees of freedom)",
                               "p-value (dimensionless)", f"verdict (tolerance {trend.tolerance_mm:g} mm)"],
            drifts, {1, 2, 3, 5}),
    }


def render_page(record: CalibrationRecord, scene: Path | None = None,
                calibration_dir: Path | None = None, history: HistoryTrend | None = None) -> str:
    """The HTML of the report of ``record``: ``scene`` is the scene file copied beside the
    page as ``scene.html`` (None: no scene), ``calibration_dir`` the directory the record was
    read from (None: in memory), named in how to make a scene; ``history`` the robot's
    calibrations over time (None: no history section)."""
    r = record
    sections = SECTIONS if history is None else (*SECTIONS[:-1], HISTORY_SECTION, SECTIONS[-1])
    return _ENVIRONMENT.get_template("report.html.j2").render(
        title=f"Calibration of {Path(r.robot.urdf).name} ({r.robot.tool_frame})",
        r=r,
        sections=sections,
        figures={**FIGURES, "history": HISTORY_FIGURE},
        scene_file=SCENE,
        summary=_summary(r),
        estimate_groups=_estimates(r),
        parameters=_parameters(r),
        observability=_observability(r),
        accuracy=_accuracy(r),
        iso9283=_iso9283(r),
        outliers=_outliers(r),
        model=_model(r),
        history=_history(history),
        rejection_factor=_num(r.outlier_rejection.factor, 3),
        num=_num,
        scene={"embedded": scene is not None, **_scene(scene, calibration_dir)},
    )
