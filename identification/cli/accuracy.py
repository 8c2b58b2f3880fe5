"""``ta40-calib accuracy POSES.csv`` or ``--calibration DIR``: :mod:`identification.accuracy`.

With ``--calibration`` it states two figures over the workspace (``--workspace``: by default
each joint's calibrated range, :mod:`identification.workspace`): the model's error against
the true arm (``model_error_rms_mm`` in the JSON, the covariance alone; also under its
older name ``expected_heldout_rms_mm``) and the
expected held-out *measured* error (``heldout_measured_rms_mm``: plus the fit's scatter
sigma per coordinate), which is what ``validate`` measures on new data. A camera
calibration states them in px (``model_error_rms_px``, ``heldout_measured_rms_px``, ``unit``
"px": :mod:`identification.camera_accuracy`), with the camera's intrinsics from ``--camera``.
"""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING

from .args import angle_unit_arg, check_input, read_poses, robot_args, stated_noise, strict_arg

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

    from ..camera_accuracy import PixelAccuracy
    from ..record import CalibrationRecord

    Array = NDArray[np.float64]
    from ..kinematic_errors import ErrorModel

__all__ = ["register", "run"]


def run(args: argparse.Namespace) -> int:
    from ta40_pin.errors import ParameterError

    from ..accuracy import predict_accuracy, record_prediction
    from ..instruments import measurement_model
    from ..kinematic_errors import ErrorModel
    from ..record import CalibrationRecord
    from ..workflow import load_robot
    from ..workspace import WORKSPACES

    if (args.poses is None) == (args.calibration is None):
        raise ParameterError("give a pose file (POSES.csv) or --calibration DIR, not both or neither")
    if args.camera is not None and args.calibration is None:
        raise ParameterError("--camera is for --calibration DIR of a camera calibration")
    if args.calibration is not None:
        record = CalibrationRecord.read(args.calibration, args.accept_modified)
        _check_camera(record.sigma, record.sigma_unit, args.camera, args.calibration)
        workspace = (args.workspace if args.workspace in WORKSPACES
                     else _checked_poses(args, args.workspace, ErrorModel(record.nominal_robot())))
        if record.sigma_unit == "px":
            return _camera_accuracy(args, record, workspace)
        prediction, where = record_prediction(record, workspace)
        if not isinstance(workspace, str):
            where = f"the {len(workspace)} poses of {args.workspace}"
        what = (f"{args.calibration}: the identified covariance ({record.n_poses} poses, sigma "
                f"{record.sigma:.4g} {record.sigma_unit} per coordinate)")
    else:
        em = ErrorModel(load_robot(args.urdf, args.tool_frame))
        q = _checked_poses(args, args.poses, em)
        model = (measurement_model("pose", position_noise_mm=args.noise_mm) if args.measurement == "pose"
                 else measurement_model("point"))
        prediction = predict_accuracy(em, q, args.noise_mm, model)
        what = f"{args.poses}: {len(q)} poses, {args.measurement} measurement, noise {args.noise_mm:g} mm"
        where = f"{len(prediction.per_pose_rms_mm)} poses uniform within the URDF joint limits"
    if args.json:
        print(json.dumps({"source": what, "unit": "mm", "n_parameters": prediction.n_parameters,
                          "workspace": where, "model_error_rms_mm": prediction.rms_mm,
                          "expected_heldout_rms_mm": prediction.rms_mm, "p95_mm": prediction.p95_mm,
                          "heldout_rms_bound95_mm": prediction.rms_bound95_mm,
                          "heldout_measured_rms_mm": prediction.heldout_measured_rms_mm,
                          "heldout_measured_p95_mm": prediction.measured_p95_mm,
                          "workspace_poses": len(prediction.per_pose_rms_mm)}, indent=1))
        return 0
    print(f"predicted accuracy from {what}; {prediction.n_parameters} identifiable parameters; "
          f"over {where} (Cramer-Rao):")
    print(f"  model error against the true arm: RMS {prediction.rms_mm:.4g} mm, 95th percentile "
          f"{prediction.p95_mm:.4g} mm; one calibration's RMS below {prediction.rms_bound95_mm:.4g} mm "
          "with 95% probability")
    if prediction.heldout_measured_rms_mm is not None:
        scatter = "the fit's scatter" if args.calibration is not None else "the instrument's noise only"
        print(f"  expected held-out measured error (what validate measures: plus {scatter}): RMS "
              f"{prediction.heldout_measured_rms_mm:.4g} mm, 95th percentile "
              f"{prediction.measured_p95_mm:.4g} mm")
    return 0


def _checked_poses(args: argparse.Namespace, path: str, em: ErrorModel) -> NDArray[np.float64]:
    """The joints of a pose file, through the input policy (identification.checks.check_input)."""

    table = read_poses(path, em.n_joints, args.angle_unit, em.joint_types)
    check_input(em, table, args.strict)
    return table.q_rad


def _check_camera(sigma: float, unit: str, camera: str | None, where: str) -> None:
    """A camera's accuracy is in px and needs its intrinsics (the record does not hold them);
    --camera is for a camera's calibration only."""
    from ta40_pin.errors import ParameterError

    if unit == "px" and camera is None:
        raise ParameterError(f"{where}: a camera calibration (scatter {sigma:.4g} px): its accuracy is in px "
                             "and needs the camera's intrinsics: pass --camera camera_info.yaml")
    if unit != "px" and camera is not None:
        raise ParameterError(f"--camera {camera}: {where} is not a camera calibration (its scatter is in "
                             f"{unit}): leave --camera out")


def _camera_accuracy(args: argparse.Namespace, record: CalibrationRecord, workspace: str | Array) -> int:
    """``accuracy --calibration DIR --camera CAM.yaml`` of a camera calibration: px."""
    from ..camera_accuracy import record_pixel_prediction
    from ..instruments import read_camera_info

    prediction, where = record_pixel_prediction(record, read_camera_info(args.camera), workspace)
    if not isinstance(workspace, str):
        where = f"the {len(workspace)} poses of {args.workspace}"
    instrument = [e.name for e in record.instrument]
    covariance = "the parameters and the target offsets"
    if _on_the_tool(instrument):
        covariance = "the parameters and the hand-eye transform (the camera on the tool)"
    if prediction.intrinsics:
        covariance = ("the parameters, the target offsets and the camera's intrinsics (estimated with the "
                      "arm: their uncertainty included)")
    what = (f"{args.calibration}: the identified covariance of {covariance} ({record.n_poses} poses, sigma "
            f"{prediction.sigma_px:.4g} px per pixel coordinate), camera {args.camera}")
    if args.json:
        print(json.dumps({"source": what, "unit": "px",
                          "n_parameters": prediction.n_arm_parameters + len(instrument),
                          "n_arm_parameters": prediction.n_arm_parameters,
                          "instrument_parameters": instrument,
                          "workspace": where, "model_error_rms_px": prediction.model_error_rms_px,
                          "model_error_p95_px": prediction.model_error_p95_px,
                          "heldout_rms_bound95_px": prediction.rms_bound95_px,
                          "heldout_measured_rms_px": prediction.heldout_measured_rms_px,
                          "heldout_measured_p95_px": prediction.measured_p95_px,
                          "workspace_poses": prediction.n_workspace, "readings": prediction.n_readings,
                          **({"estimated_intrinsics": [f"camera.{n}" for n in prediction.intrinsics],
                              "intrinsics_uncertainty": "included"} if prediction.intrinsics else {})},
                         indent=1))
        return 0
    print(f"predicted accuracy from {what}; {_estimated(prediction, instrument)}; over the "
          f"{prediction.n_readings} target readings the camera sees at {where} (Cramer-Rao):")
    print(f"  model error against the true arm's pixels: RMS {prediction.model_error_rms_px:.4g} px, 95th "
          f"percentile {prediction.model_error_p95_px:.4g} px; one calibration's RMS below "
          f"{prediction.rms_bound95_px:.4g} px with 95% probability")
    print(f"  expected held-out measured reprojection error (what validate --camera measures: plus the fit's "
          f"scatter): RMS {prediction.heldout_measured_rms_px:.4g} px, 95th percentile "
          f"{prediction.measured_p95_px:.4g} px")
    return 0


def _on_the_tool(instrument: list[str]) -> bool:
    """Whether a camera calibration's instrument is a camera on the tool (its hand-eye transform)."""
    return any(name.startswith("camera.trans_") for name in instrument)


def _estimated(prediction: PixelAccuracy, instrument: list[str]) -> str:
    """What a camera calibration estimated: the arm's parameters and the board's pose (and the
    intrinsics), the camera's pose on the flange, or the targets' offsets (a board's 6 parameters,
    not its points' 3 K offsets, are the unknowns)."""
    arm = f"{prediction.n_arm_parameters} identified arm parameters"
    if _on_the_tool(instrument):
        return f"{arm} and the camera's pose on the flange (6 parameters; the board's pose: the registration)"
    if any(name.startswith("board.") for name in instrument):
        m = len(prediction.intrinsics)
        points = (prediction.n_parameters - prediction.n_arm_parameters - m) // 3
        board = f"{arm} and the board's pose on the tool (6 parameters; its {points} points follow from it)"
        return board + (f" and the camera's {m} intrinsics ({', '.join(prediction.intrinsics)})" if m else "")
    return f"{arm} and {len(instrument)} instrument parameters (the targets' offsets, 3 each)"


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``accuracy`` to the command line's subcommands."""

    p = sub.add_parser("accuracy", help="the accuracy a pose set will reach (or a calibration has)")
    p.add_argument("poses", nargs="?", help="CSV with header q1,...,qn (rad): the poses to be measured "
                                            "(ta40-calib plan writes one)")
    p.add_argument("--calibration", metavar="DIR", help="instead: a directory written by calibrate "
                                                       "(its identified covariance)")
    p.add_argument("--noise-mm", type=stated_noise("mm"), default=0.05,
                   help="instrument noise per coordinate, mm (0.0001 to 100; default 0.05)")
    p.add_argument("--workspace", default="calibrated", metavar="calibrated|limits|data|POSES.csv",
                   help="with --calibration, where to predict: uniform within each joint's calibrated "
                        "range (min..max over the rows the fit kept; default), within the URDF joint "
                        "limits (extrapolates joint terms), at the poses the fit kept (data: their own "
                        "joint combinations, at most 500), or at the poses of a CSV q1,...,qn (rad)")
    p.add_argument("--measurement", choices=("point", "pose"), default="point",
                   help="what the instrument will measure (default point)")
    p.add_argument("--camera", metavar="CAMERA_INFO.yaml",
                   help="with --calibration of a camera calibration: the camera's intrinsics (as given to "
                        "calibrate and validate); the accuracy is then in px")
    robot_args(p)
    angle_unit_arg(p)
    strict_arg(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=run)
