"""``ta40-calib accuracy POSES.csv`` or ``--calibration DIR``: :mod:`identification.accuracy`."""

from __future__ import annotations

import argparse
import json

__all__ = ["register"]


def _cmd_accuracy(args: argparse.Namespace) -> int:
    from ta40_pin.errors import ParameterError

    from .accuracy import predict_accuracy, predict_from_covariance, record_covariance
    from .cmd_plan import read_poses
    from .error_model import ErrorModel
    from .measurements import measurement_model
    from .record import CalibrationRecord
    from .workflow import load_robot

    if (args.poses is None) == (args.calibration is None):
        raise ParameterError("give a pose file (POSES.csv) or --calibration DIR, not both or neither")
    if args.calibration is not None:
        record = CalibrationRecord.read(args.calibration)
        em, covariance, columns, x = record_covariance(record)
        prediction = predict_from_covariance(em, covariance, columns, x, n_poses=record.n_poses)
        what = (f"{args.calibration}: the identified covariance ({record.n_poses} poses, sigma "
                f"{record.sigma:.4g} {record.sigma_unit})")
    else:
        em = ErrorModel(load_robot(args.urdf, args.tool_frame))
        q = read_poses(args.poses, em.n_joints)
        model = (measurement_model("pose", position_noise_mm=args.noise_mm) if args.measurement == "pose"
                 else measurement_model("point"))
        prediction = predict_accuracy(em, q, args.noise_mm, model)
        what = f"{args.poses}: {len(q)} poses, {args.measurement} measurement, noise {args.noise_mm:g} mm"
    if args.json:
        print(json.dumps({"source": what, "n_parameters": prediction.n_parameters,
                          "expected_heldout_rms_mm": prediction.rms_mm, "p95_mm": prediction.p95_mm,
                          "heldout_rms_bound95_mm": prediction.rms_bound95_mm,
                          "workspace_poses": len(prediction.per_pose_rms_mm)}, indent=1))
        return 0
    print(f"predicted accuracy from {what}; {prediction.n_parameters} identifiable parameters; "
          f"over {len(prediction.per_pose_rms_mm)} workspace poses (Cramer-Rao):")
    print(f"  expected held-out RMS {prediction.rms_mm:.4g} mm, 95th percentile of the error "
          f"{prediction.p95_mm:.4g} mm; one calibration's held-out RMS below "
          f"{prediction.rms_bound95_mm:.4g} mm with 95% probability")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``accuracy`` to the command line's subcommands."""
    from .cli import _positive_float, _robot_args

    p = sub.add_parser("accuracy", help="the accuracy a pose set will reach (or a calibration has)")
    p.add_argument("poses", nargs="?", help="CSV with header q1,...,qn (rad): the poses to be measured "
                                            "(ta40-calib plan writes one)")
    p.add_argument("--calibration", metavar="DIR", help="instead: a directory written by calibrate "
                                                       "(its identified covariance)")
    p.add_argument("--noise-mm", type=_positive_float, default=0.05,
                   help="instrument noise per coordinate, mm (default 0.05)")
    p.add_argument("--measurement", choices=("point", "pose"), default="point",
                   help="what the instrument will measure (default point)")
    _robot_args(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=_cmd_accuracy)
