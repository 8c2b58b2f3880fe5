"""Beyond geometry: every error model on simulated compliant arms and on the real UR5.

Cases (each with its own held-out poses):

* ``ta40 compliance``: a TA-40 sagging under gravity (1.5 mm RMS at the tool, joint
  compliance times the torques of unit masses at the link origins) with a 50 kg payload
  on some poses, 200 poses, 0.05 mm noise;
* ``ta40 compliance 18``: the same arm with 18 poses (0.1 mm noise);
* ``panda harmonics``: a Franka Panda with transmission errors (first and second
  harmonics of each joint angle, 0.5 mrad), 300 poses, 0.1 mm noise;
* ``ur5 twisted``: a UR5 whose links 2-4 turn about all three axes under the moments
  they carry (2e-5 rad/(N m), 1 kg lumped masses) with 0-10 kg on the tool 0.3 m off its
  axis: deflection that no joint compliance holds (Meggiolaro's generalized compliance);
* ``ur5 real``: the shared real UR5 (data/ur5_gts3800): calib.csv -> valid.csv.

Meggiolaro's generalized compliance (``generalized``: each frame's 6 errors linear in the
wrench it carries, 36 parameters a frame before the rank test) is run on every case for
comparison; it is no candidate of ``auto``.

For each model (geometric, compliance, harmonic1, harmonic, full) and for ``auto``: the
identified parameters, the 5-fold CV RMS and its standard error (the selection's), the
held-out RMS (against the true positions for the simulations, the measured ones for the
real UR5), and the time of ``calibrate_measurements`` (outlier rejection on). **Targets:
auto at or below geometric everywhere; UR5 held-out 0.114 -> at most 0.108 mm; every
calibration by ``auto`` under 5 s.**


FIGAROH (``include_non_geometric``, joint elasticity) is run when it can be imported
from ``--figaroh-python`` (its own environment); otherwise the JSON says why not.

    python benchmarks/bench_non_geometric.py [--json-out PATH] [--figaroh-python /tmp/figaroh-venv/bin/python]
"""

from __future__ import annotations

import argparse
import subprocess
import time
from pathlib import Path

import numpy as np
from _common import emit, environment

from identification.data import MeasurementSet, read_measurements
from identification.error_model import ErrorModel
from identification.models import MODELS, NonGeometricModel, Payload
from identification.models.generalized import GeneralizedCompliance
from identification.models.nongeometric import OTHER_MODELS
from identification.simulation import random_errors, simulate
from identification.workflow import calibrate_measurements, load_robot
from ta40_pin.robots import load_robot_by_name

UR5_DATA = Path(__file__).resolve().parent.parent / "data" / "ur5_gts3800"


def simulated(robot, **kw):
    ex = simulate(ErrorModel(robot), n_heldout=300, seed=0, **kw)
    return ex.calibration, ex.heldout, ex.heldout_true_mm


def twisted_ur5():
    """The ``ur5 twisted`` case: truth from the generalized model itself."""
    robot = load_robot_by_name("ur5")
    payload = Payload(0.0, (0.0, 0.3, 0.1))
    truth = NonGeometricModel(robot, (GeneralizedCompliance("lumped", None, payload),))
    rng = np.random.default_rng(1)
    x = np.r_[random_errors(ErrorModel(robot), rng), np.zeros(truth.n_parameters - truth.n_geometric)]
    for k in (1, 2, 3):
        for a in "xyz":
            x[truth.layout.index(f"frame{k}.rot_{a}_per_m{a}")] = 2e-5
    instrument = simulate(ErrorModel(robot), n_poses=3, n_heldout=1, seed=0).instrument

    def measured(n, s):
        q = ErrorModel(robot).random_configurations(n, seed=s)
        mass = np.random.default_rng(s + 7).uniform(0.0, 10.0, n)
        exact = instrument.apply(truth.positions_mm(x, q, mass))
        noisy = exact + np.random.default_rng(s + 100).normal(0.0, 0.03, exact.shape)
        return MeasurementSet(q, noisy, payload_kg=mass), exact

    (calibration, _), (heldout, truth_mm) = measured(250, 1), measured(300, 2)
    return robot, calibration, heldout, truth_mm, {"payload": payload, "masses": "lumped"}


def cases() -> dict:
    ta40 = load_robot()
    panda = load_robot_by_name("panda")
    ur5 = load_robot(UR5_DATA / "robot.urdf")
    calib, valid = (read_measurements(UR5_DATA / f, 6) for f in ("calib.csv", "valid.csv"))
    return {
        "ta40 compliance": (ta40, *simulated(ta40, n_poses=200, noise_mm=0.05, deflection_mm=1.5), {}),
        "ta40 compliance 18": (ta40, *simulated(ta40, n_poses=18, noise_mm=0.1, deflection_mm=1.5), {}),
        "panda harmonics": (panda, *simulated(panda, n_poses=300, noise_mm=0.1, harmonic_mrad=0.5), {}),
        "ur5 twisted": twisted_ur5(),
        "ur5 real": (ur5, calib, valid, valid.positions_mm, {}),
    }


def held_out_mm(calibration, heldout: MeasurementSet, truth_mm: np.ndarray) -> float:
    error = calibration.result.predict_mm(heldout.q_rad, heldout.payload_kg) - truth_mm
    return float(np.sqrt(np.mean(np.sum(error**2, axis=1))))


def run_case(robot, calib: MeasurementSet, heldout: MeasurementSet, truth_mm: np.ndarray,
             options: dict) -> dict:
    rows = {}
    for model in MODELS + OTHER_MODELS + ("auto",):
        start = time.perf_counter()
        try:
            calibration = calibrate_measurements(robot, calib, model=model, force=True, **options)
        except Exception as err:  # a model the poses cannot carry (18 poses, full): say so
            rows[model] = {"error": f"{err.__class__.__name__}: {err}"}
            continue
        seconds = time.perf_counter() - start
        rows[model] = {"parameters": calibration.result.identifiable.count,
                       "held_out_rms_mm": held_out_mm(calibration, heldout, truth_mm), "seconds": seconds}
        if model == "auto":
            selection = calibration.selection
            rows[model]["chosen"] = selection.chosen
            for c in selection.candidates:
                rows.setdefault(c.name, {}).update(
                    {"cv_rms_mm": None if c.skipped else c.cv_rms_mm,
                     "cv_se_mm": None if c.skipped else c.cv_se_mm, "cv_skipped": c.skipped})
    return rows


FIGAROH_PROBE = "import figaroh, sys; print(getattr(figaroh, '__version__', 'unknown'))"


def figaroh_status(python: str | None) -> dict:
    """Whether FIGAROH can be run here, and if not, why (never a fake number)."""
    if not python:
        return {"run": False, "why": "no --figaroh-python given (FIGAROH needs its own environment)"}
    try:
        probe = subprocess.run([python, "-c", FIGAROH_PROBE], capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as err:
        return {"run": False, "why": f"{python} cannot be started: {err}"}
    if probe.returncode != 0:
        return {"run": False, "why": f"figaroh does not import in {python}: "
                + (probe.stderr.strip().splitlines() or ["?"])[-1]}
    return {"run": False, "version": probe.stdout.strip(),
            "why": "figaroh imports, but its calibration runs from a YAML configuration of its own robot "
                   "description and data layout; no adapter to these simulated files is written yet"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json-out", type=Path)
    parser.add_argument("--figaroh-python", help="a Python with figaroh installed (its own venv)")
    args = parser.parse_args()
    results = {name: run_case(*case) for name, case in cases().items()}
    lines = [f"{'case':20s} {'model':10s} {'params':>6s} {'CV mm':>8s} {'SE mm':>7s} {'held-out mm':>11s} "
             f"{'time s':>6s}"]
    for name, rows in results.items():
        for model, row in rows.items():
            if "error" in row:
                lines.append(f"{name:20s} {model:10s} {row['error'][:70]}")
                continue
            cv = "-" if row.get("cv_rms_mm") is None else f"{row['cv_rms_mm']:.4f}"
            se = "-" if row.get("cv_se_mm") is None else f"{row['cv_se_mm']:.4f}"
            label = f"auto:{row['chosen']}" if model == "auto" else model
            lines.append(f"{name:20s} {label:10s} {row['parameters']:6d} {cv:>8s} {se:>7s} "
                         f"{row['held_out_rms_mm']:11.4f} {row['seconds']:6.2f}")
    figaroh = figaroh_status(args.figaroh_python)
    lines.append(f"FIGAROH: {'run' if figaroh['run'] else 'not run'}: {figaroh['why']}")
    report = {"environment": environment(), "cases": results, "figaroh": figaroh}
    emit(report, "\n".join(lines), args.json_out)


if __name__ == "__main__":
    main()
