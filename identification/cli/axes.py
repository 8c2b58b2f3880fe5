"""``ta40-calib axes DATA.csv [DIR]``: each joint axis by circle point analysis, and its
angle and distance to the axes of a calibration (or of the nominal model registered on
the data)."""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING

from ..spelling import plural
from .args import check_input, strict_arg, unit_args

if TYPE_CHECKING:
    from ..data import MeasurementSet
    from ..estimation import CalibrationResult
    from ..kinematic_errors import ErrorModel
    from ..record import CalibrationRecord

__all__ = ["register", "run"]
# numpy and the rest are imported inside the functions: `ta40-calib --help` stays light.


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``axes`` to the command line's subcommands."""
    p = sub.add_parser("axes", help="joint axes from circles (one joint moving at a time), against a "
                                    "calibration's axes")
    p.add_argument("data", help="point CSV (q1..qn,x,y,z) with rows where one joint alone moves")
    p.add_argument("calibration", nargs="?",
                   help="a directory written by calibrate (default: the nominal model, registered on "
                        "these points)")
    p.add_argument("--urdf", help="robot URDF (default: the bundled TA-40, or the calibration's)")
    p.add_argument("--tool-frame", help="frame whose position is measured (default: tool)")
    unit_args(p)
    strict_arg(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from ..axes import check_circles, compare_axes, joint_circles
    from ..data import read_measurements
    from ..kinematic_errors import ErrorModel
    from ..workflow import load_robot

    if args.calibration is not None:
        from ..record import CalibrationRecord

        record = CalibrationRecord.read(args.calibration, args.accept_modified)
        robot = record.nominal_robot() if args.urdf is None else load_robot(args.urdf, args.tool_frame)
        against = f"the calibration {args.calibration}"
    else:
        robot, record = load_robot(args.urdf, args.tool_frame), None
        against = "the nominal model, registered on these points"
    em = ErrorModel(robot)
    data = read_measurements(args.data, em.n_joints, args.angle_unit, args.length_unit, em.joint_types)
    check_input(em, data, args.strict)
    if not data.instrument_class.tool_points:
        from ta40_pin.errors import CalibrationError

        raise CalibrationError(f"{data.source}: circle point analysis takes tool points (header "
                               f"q1..qn,x,y,z), not {data.measurement_kind} readings")
    circles = joint_circles(data)
    check_circles(circles, data.source)
    result = _model(em, data, record)
    rows = []
    for c in compare_axes(circles, result):
        rows.append({"joint": em.joint_names[c.circle.joint], "q_column": f"q{c.circle.joint + 1}",
                     "points": c.circle.n_points, "direction": c.circle.direction.tolist(),
                     "position_mm": c.circle.centre_mm.tolist(), "radius_mm": c.circle.radius_mm,
                     "circle_rms_mm": c.circle.circle_rms_mm, "plane_rms_mm": c.circle.plane_rms_mm,
                     "angle_to_model_mrad": 1e3 * c.angle_rad, "distance_to_model_mm": c.distance_mm})
    if args.json:
        print(json.dumps({"data": data.source, "against": against, "axes": rows}, indent=1))
        return 0
    print(f"{plural(len(rows), 'circle')} in {data.source}; axes in the instrument frame (mm), "
          f"against {against}:")
    for r in rows:
        d, p = r["direction"], r["position_mm"]
        print(f"  {r['q_column']} ({r['joint']}, {r['points']} points, radius {r['radius_mm']:.1f} mm, "
              f"circle RMS {r['circle_rms_mm']:.4f} mm): direction ({d[0]:+.6f}, {d[1]:+.6f}, {d[2]:+.6f}), "
              f"through ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}); angle {r['angle_to_model_mrad']:.4f} mrad, "
              f"distance {r['distance_to_model_mm']:.4f} mm to the model's axis")
    return 0


def _model(em: ErrorModel, data: MeasurementSet, record: CalibrationRecord | None) -> CalibrationResult:
    """The model to compare with: the record's calibration (its errors on this robot, its
    registration), else the nominal arm registered on the points (Kabsch)."""
    import numpy as np

    from ..estimation import CalibrationResult, Registration, register_points
    from ..redundancy import analytical_elimination

    identifiable = analytical_elimination(em, "point")
    if record is None:
        registration = register_points(em.positions_mm(np.zeros(em.n_parameters), data.q_rad),
                                       data.positions_mm)
        x = np.zeros(em.n_parameters)
    else:
        registration = Registration(np.array(record.registration.rotation),
                                    np.array(record.registration.translation_mm))
        x = np.zeros(em.n_parameters)
        for estimate in record.estimates:
            if estimate.name in em.layout:
                x[em.layout.index(estimate.name)] = estimate.value
    return CalibrationResult(em, registration, identifiable, x, np.zeros(0), np.zeros((0, 0)),
                             np.zeros((0, 3)), float("nan"), np.zeros(0), float("nan"), 0, True, "")
