"""The summaries that calibrate, validate and demo print: the text lines and the --json objects."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING

from ..spelling import plural

if TYPE_CHECKING:
    from ..estimation import CalibrationResult
    from ..record import CalibrationRecord
    from ..validation import Validation
    from ..workflow import Calibration


CALIBRATION_FILES = ("calibrated.urdf", "nominal.urdf", "report.json", "poses.csv", "model.json")
DH_FILE = "ta40_calibrated_dh.urdf"
"""Written beside them for the TA-40 (identification.dh_export.DH_URDF)."""


def _written(out: Path) -> list[str]:
    """The files a calibration wrote into ``out``: CALIBRATION_FILES, the DH-offset URDF of a TA-40 and
    the fitted camera_info.yaml of a camera whose intrinsics were estimated."""
    return [str(out / name) for name in (*CALIBRATION_FILES, DH_FILE, "camera_info.yaml")
            if (out / name).exists()]


def _print_intrinsics(result: CalibrationResult) -> None:
    """A camera's intrinsics estimated with the arm (``measurement.reference.intrinsics``): each with
    its std, or 'not determined', and how its distortion terms were chosen."""
    reference = result.measurement.fitted_settings(result)[1]
    if "intrinsics" not in reference:
        return
    cells = [f"{name.split('.', 1)[1]} {e['value']:.6g} +- {e['std']:.2g}" if e["determined"]
             else f"{name.split('.', 1)[1]} not determined" for name, e in reference["intrinsics"].items()]
    choice = reference.get("distortion_choice", {})
    how = f", by {choice['folds']}-fold cross-validation" if choice else ""
    print(f"camera intrinsics (distortion terms: {', '.join(reference['distortion_terms']) or 'none'}{how}): "
          f"{'; '.join(cells)}")


def warn(calibration: Calibration, *more: str | None) -> None:
    for warning in (*calibration.warnings, *more):
        if warning:
            print(f"warning: {warning}", file=sys.stderr)


def calibration_summary(record: CalibrationRecord, out: Path | None) -> dict:
    """What --json prints for a calibration: report.json's headline numbers, and the files."""
    report = record.to_dict()
    keys = ("n_poses", "fixed_parameters", "outliers", "warnings", "rms_residual_mm", "max_residual_mm",
            "sigma", "sigma_unit", "sigma_mm", "nominal_registered_rms_mm", "condition_number", "iterations",
            "converged")
    return {
        "files": _written(out) if out is not None else [],
        "data": report["data"],
        "identifiable": len(record.identifiable),
        "n_parameters": len(record.identifiable) + len(record.eliminated),
        "model": report["model"],
        **{key: report[key] for key in keys},
    }


def print_calibration(calibration: Calibration, out: Path | None) -> None:
    """The text summary of a calibration; ``out`` None: its files are not kept."""
    if calibration.fixed:
        print(f"kept at nominal (not determined by these data): {', '.join(calibration.fixed)}")
    unit = calibration.result.measurement.distance_unit
    if calibration.threshold_mm is None:
        print("outlier rejection off")
    elif calibration.outliers:
        sigma_hat_mm = calibration.sigma_hat_mm
        assert sigma_hat_mm is not None  # the robust fit sets it with the threshold
        rows = ", ".join(f"row {o.row} ({o.distance_mm:.3g} {unit})" for o in calibration.outliers[:10])
        more = " ..." if len(calibration.outliers) > 10 else ""
        print(f"{plural(len(calibration.outliers), 'outlier')} left out: {rows}{more}; threshold "
              f"{calibration.threshold_mm:.3g} {unit} = "
              f"{calibration.threshold_mm / sigma_hat_mm:.3g} x robust sigma "
              f"{calibration.sigma_hat_mm:.3g} {unit}")
    elif not calibration.kept_candidates:  # candidates kept: calibrate_measurements' warning says so
        print(f"no outliers (threshold {calibration.threshold_mm:.3g} {unit})")
    result = calibration.result
    ident = result.identifiable
    selection = calibration.selection
    if selection is not None:
        cells = [f"{c.name} {c.cv_rms:.4f}+-{c.cv_se:.4f} {selection.unit} ({c.n_parameters} parameters)"
                 if not c.skipped else f"{c.name} skipped ({c.skipped})" for c in selection.candidates]
        print(f"model: {selection.chosen}, by {selection.folds}-fold cross-validation "
              f"(CV RMS: {'; '.join(cells)}): {selection.reason}")
    else:
        print(f"model: {calibration.requested_model}")
    print(f"identifiable parameters: {ident.count} of {result.error_model.n_parameters} "
          f"({len(ident.eliminated)} eliminated by the structure rules and the rank of the joint terms)")
    initial = calibration.initial
    if initial is not None:
        joints = ", ".join(f"q{c.joint + 1}" for c in initial.circles)
        kept = ", ".join(f"q{j + 1}" for j in initial.without_circle)
        print(f"initial estimate: circle point analysis of {initial.source} (axes of {joints}"
              f"{'; ' + kept + ' without a usable circle, from the points alone' if kept else ''}), "
              f"RMS {initial.circle_rms_mm:.4f} mm on its points; it starts {initial.data_rms_mm:.4g} mm "
              f"from the data, the registered nominal arm {initial.nominal_rms_mm:.4g} mm")
    state = "converged" if result.converged else "did NOT converge"
    px = result.measurement.reading_size == 2  # a camera: residuals in pixels
    unit = "px" if px else "mm"
    position = "" if len(result.measurement.position_rows) == result.measurement.rows else "position "
    if px or not result.measurement.position_rows:
        position = ""
    print(f"calibration: {result.n_poses} poses, {state} after {plural(result.iterations, 'iteration')}; "
          f"RMS {position}residual {fixed(result.rms_residual_mm)} {unit}, "
          f"max {fixed(result.max_residual_mm)} {unit}, "
          f"sigma {fixed(result.sigma_mm)} {unit}, condition number {result.condition_number:.3g}")
    if result.instrument.size and not px:
        names = result.measurement.instrument_layout.names
        more = ", ..." if len(names) > 3 else ""
        print(f"instrument parameters: {len(names)} ({', '.join(names[:3])}{more}), "
              "in report.json's instrument_estimates")
    _print_intrinsics(result)
    if out is not None:
        *first, last = _written(out)
        print(f"wrote {', '.join(first)} and {last}")


def fixed(value: float) -> str:
    """Four decimals where they are the significant digits (1e-3..1e4), else four significant
    digits: a sigma of 1e300 is not 300 digits long."""
    return f"{value:.4f}" if 1e-3 <= abs(value) < 1e4 else f"{value:.4g}"


def print_validation(check: Validation) -> None:
    from ..instruments import MEASUREMENT_MODELS

    unit = check.unit

    def errors(stats: dict[str, float]) -> str:
        text = f"RMS {stats[f'rms_{unit}']:.4f} {unit}, max {stats[f'max_{unit}']:.4f} {unit}"
        if "rms_deg" in stats:  # a pose's orientation
            text += f", orientation RMS {stats['rms_deg']:.4f} deg, max {stats['max_deg']:.4f} deg"
        return text

    if check.measurement == "point":
        print(f"held-out ({check.n_poses} poses): before (nominal, registered) {errors(check.before)}; "
              f"after {_validated_models(check)}")
        return
    readings = "" if check.n_readings in (None, check.n_poses) else f", {check.n_readings} readings"
    compared = MEASUREMENT_MODELS[check.measurement].compared
    print(f"held-out {compared} ({check.n_poses} poses{readings}; {unit}): before "
          f"(nominal arm, instrument fitted to these data) {errors(check.before)}; after ({check.model} "
          f"model, calibrated instrument) {errors(check.after)}")


def _validated_models(check: Validation) -> str:
    """Each figure of a tool-point validation with the model it is: the complete model of
    model.json, or the calibrated URDF alone (geometric errors only); the evaluated one first."""
    def figure(what: str, stats: dict[str, float] | None) -> str | None:
        return None if stats is None else f"{what} RMS {stats['rms_mm']:.4f} mm, max {stats['max_mm']:.4f} mm"

    name = f"{check.model} " if check.evaluated == "model.json" else ""
    complete = figure(f"complete {name}model (model.json)", check.after_complete)
    urdf = figure("calibrated URDF alone (geometric errors only)", check.after_urdf)
    first, second = (complete, urdf) if check.evaluated == "model.json" else (urdf, complete)
    return "; ".join(text for text in (first, second) if text is not None)
