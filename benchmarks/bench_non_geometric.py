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


FIGAROH (``include_non_geometric``, joint elasticity) is run on ``ur5 compliance`` (the
UR5 of data/ sagging under gravity: joint compliance times the torques of 1 kg at each
link origin, 0.5 mm RMS, 200 poses, 0.03 mm noise; FIGAROH gets a URDF with those same
masses) from ``--figaroh-python`` (its own environment, e.g. ``python -m venv
/tmp/figaroh-venv && /tmp/figaroh-venv/bin/pip install figaroh``) by
``benchmarks/figaroh_driver.py``: once as its API runs it, once with the elasticity
parameters its selection drops put back. Without it, the JSON says why not.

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
from identification.kinematic_errors import ErrorModel
from identification.metrics import rms
from identification.simulation import simulate, simulate_wrench_compliant
from identification.terms import MODELS, Payload
from identification.terms.nongeometric import OTHER_MODELS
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
    entries = {f"frame{k}.rot_{a}_per_m{a}": 2e-5 for k in (1, 2, 3) for a in "xyz"}
    calibration, heldout, truth_mm = simulate_wrench_compliant(robot, entries, payload, seed=1)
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
        "ur5 compliance": (ur5, *simulated(ur5, n_poses=200, noise_mm=0.03, deflection_mm=0.5), {}),
        "ur5 real": (ur5, calib, valid, valid.positions_mm, {}),
    }


def held_out_mm(calibration, heldout: MeasurementSet, truth_mm: np.ndarray) -> float:
    return rms(calibration.result.predict_mm(heldout.q_rad, heldout.payload_kg) - truth_mm)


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
                    {"cv_rms": None if c.skipped else c.cv_rms,
                     "cv_se": None if c.skipped else c.cv_se, "cv_skipped": c.skipped})
    return rows


FIGAROH_CONFIG = """robot:
  name: ur5
tasks:
  calibration:
    enabled: true
    type: kinematic_calibration
    parameters:
      calibration_level: full_params
      include_non_geometric: true
      regularization_coefficient: 0.0
      outlier_threshold: 1.0
    kinematics:
      base_frame: universe
      tool_frame: tool
      free_flying_base: false
    measurements:
      markers:
        - ref_joint: wrist_3
          measure: [true, true, true, false, false, false]
    data:
      source_file: calib.csv
      number_of_samples: {n}
"""


def _figaroh_files(directory: Path, robot, calib: MeasurementSet, heldout: MeasurementSet) -> None:
    """FIGAROH's inputs: the URDF with 1 kg at each chain link (our lumped masses), its
    configuration and its CSV layout (x1, y1, z1 in m, one column per joint)."""
    import re

    urdf = robot.urdf or ""
    em = ErrorModel(robot)
    moved = {robot.model.names[j] for j in em.chain}
    for joint in re.finditer(r'<joint name="([^"]+)".*?<child link="([^"]+)"', urdf, re.S):
        mass = "1.0" if joint.group(1) in moved else "1e-9"
        link = rf'(<link name="{joint.group(2)}"><inertial><mass value=")[^"]+"'
        urdf = re.sub(link, rf'\g<1>{mass}"', urdf)
    (directory / "robot.urdf").write_text(urdf)
    (directory / "config.yaml").write_text(FIGAROH_CONFIG.format(n=len(calib)))
    for name, data in (("calib.csv", calib), ("heldout.csv", heldout)):
        rows = [",".join(["x1", "y1", "z1"] + em.joint_names)]
        rows += [",".join(repr(float(v)) for v in (*(p * 1e-3), *q))
                 for q, p in zip(data.q_rad, data.positions_mm)]
        (directory / name).write_text("\n".join(rows) + "\n")


def figaroh_run(python: str | None, case) -> dict:
    """FIGAROH on ``case``, in its own Python; never a fake number: why not, if it cannot run."""
    import json as json_module
    import tempfile

    if not python:
        return {"run": False, "why": "no --figaroh-python given (FIGAROH needs its own environment)"}
    robot, calib, heldout, truth_mm, _ = case
    driver = Path(__file__).resolve().parent / "figaroh_driver.py"
    out: dict = {"run": True, "case": "ur5 compliance", "variants": {}}
    with tempfile.TemporaryDirectory() as tmp:
        _figaroh_files(Path(tmp), robot, calib, heldout)
        for variant, flags in (("as its API runs it", []), ("elasticity put back", ["--keep-elasticity"])):
            try:
                done = subprocess.run([python, str(driver), tmp, *flags], capture_output=True, text=True,
                                      timeout=900)
            except (OSError, subprocess.TimeoutExpired) as err:
                out["variants"][variant] = {"why": f"{err.__class__.__name__}: {err}"}
                continue
            if done.returncode != 0:
                out["variants"][variant] = {"why": (done.stderr.strip().splitlines() or ["?"])[-1]}
                continue
            result = json_module.loads(done.stdout.strip().splitlines()[-1])
            predicted = np.asarray(result.pop("heldout_predicted_mm"))
            result["held_out_rms_mm"] = rms(predicted - truth_mm)
            result["calibration_rms_mm"] = rms(np.asarray(result.pop("calibration_residuals_mm")))
            result["n_parameters"] = len(result.pop("parameters"))
            out["variants"][variant] = result
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json-out", type=Path)
    parser.add_argument("--figaroh-python", help="a Python with figaroh installed (its own venv)")
    args = parser.parse_args()
    all_cases = cases()
    results = {name: run_case(*case) for name, case in all_cases.items()}
    lines = [f"{'case':20s} {'model':10s} {'params':>6s} {'CV mm':>8s} {'SE mm':>7s} {'held-out mm':>11s} "
             f"{'time s':>6s}"]
    for name, rows in results.items():
        for model, row in rows.items():
            if "error" in row:
                lines.append(f"{name:20s} {model:10s} {row['error'][:70]}")
                continue
            cv = "-" if row.get("cv_rms") is None else f"{row['cv_rms']:.4f}"
            se = "-" if row.get("cv_se") is None else f"{row['cv_se']:.4f}"
            label = f"auto:{row['chosen']}" if model == "auto" else model
            lines.append(f"{name:20s} {label:10s} {row['parameters']:6d} {cv:>8s} {se:>7s} "
                         f"{row['held_out_rms_mm']:11.4f} {row['seconds']:6.2f}")
    figaroh = figaroh_run(args.figaroh_python, all_cases["ur5 compliance"])
    if not figaroh["run"]:
        lines.append(f"FIGAROH: not run: {figaroh['why']}")
    for variant, row in figaroh.get("variants", {}).items():
        if "why" in row:
            lines.append(f"FIGAROH ({variant}): failed: {row['why']}")
        else:
            lines.append(f"FIGAROH on ur5 compliance ({variant}): {row['n_parameters']} parameters "
                         f"({len(row['elasticity_parameters'])} elasticity), calibration RMS "
                         f"{row['calibration_rms_mm']:.4f} mm, held-out {row['held_out_rms_mm']:.4f} mm, "
                         f"{row['seconds']:.1f} s")
    report = {"environment": environment(), "cases": results, "figaroh": figaroh}
    emit(report, "\n".join(lines), args.json_out)


if __name__ == "__main__":
    main()
