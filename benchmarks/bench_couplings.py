"""Does a joint-coupling term pay on a cable-driven 7R arm? A Panda twin with the WAM's couplings.

The Barrett WAM's differential drives couple joints 2-3 and 5-6: a joint's angle errs in
proportion to its partner's, dq_i = k_ij q_j. The twin is a Panda (example-robot-data,
7R) with its tool point 30 mm off the last axis, random generalized errors (1 mm,
0.2 deg), harmonics of each joint's angle (0.3 mrad), couplings k of 2-3, 3-2, 5-6 and
6-5 drawn normal with ``--coupling-mrad`` per rad, tracker noise ``--noise-mm`` per
coordinate, 216 poses over half the joint ranges (a grid-sized set, as the WAM's) and
500 held-out poses. For each coupling size it prints the held-out RMS against the true
arm of: geometric; harmonic; harmonic with the residual GP; ``auto`` (whatever it chooses);
``coupled``, harmonics and the coupling term (:mod:`identification.terms.couplings`).

    python benchmarks/bench_couplings.py [--seeds 3] [--json-out benchmarks/results/couplings.json]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import emit, environment, positive_int  # noqa: E402

from identification.calibrated_model import CalibratedModel  # noqa: E402
from identification.data import MeasurementSet  # noqa: E402
from identification.kinematic_errors import ErrorModel  # noqa: E402
from identification.metrics import rms  # noqa: E402
from identification.simulation import random_errors, random_instrument  # noqa: E402
from identification.terms import JointHarmonics  # noqa: E402
from identification.terms.couplings import DIFFERENTIAL_PAIRS, JointCouplings  # noqa: E402
from identification.workflow import calibrate_measurements  # noqa: E402
from ta40_pin.robots import load_robot_by_name  # noqa: E402

MODELS_COMPARED = ("geometric", "harmonic", "harmonic+gp", "coupled", "auto")


def twin(seed: int, coupling_mrad: float, noise_mm: float):
    """(robot, calibration set, held-out joints, held-out true positions mm)."""
    robot = load_robot_by_name("panda")
    robot = robot.with_tool(robot.tool_frame, pin.SE3(np.eye(3), np.array([0.03, 0.0, 0.05])), "tool")
    em = ErrorModel(robot)
    rng = np.random.default_rng(seed)
    true_x = random_errors(em, rng)
    instrument = random_instrument(rng)
    harmonics = JointHarmonics(2).bind(em)
    a = rng.normal(0.0, 0.3e-3, len(harmonics.parameters))
    k = rng.normal(0.0, coupling_mrad * 1e-3, len(DIFFERENTIAL_PAIRS))
    coupling = JointCouplings().bind(em)
    centre = 0.5 * (em.lower_rad + em.upper_rad)
    half = 0.25 * (em.upper_rad - em.lower_rad)

    def exact(q: np.ndarray) -> np.ndarray:
        bent = q + harmonics.basis(q) @ a + coupling.basis(q) @ k
        return instrument.apply(em.positions_mm(true_x, bent))

    q_cal = rng.uniform(centre - half, centre + half, (216, em.n_joints))
    q_val = rng.uniform(centre - half, centre + half, (500, em.n_joints))
    measured = exact(q_cal) + rng.normal(0.0, noise_mm, (216, 3))
    return robot, MeasurementSet(q_cal, measured, "<panda twin>"), q_val, exact(q_val)


def heldout_rms(robot, data, q_val, truth):
    """{model: held-out RMS mm against the true arm} and auto's choice and time."""
    out = {}
    for name in MODELS_COMPARED:
        t0 = time.perf_counter()
        calibration = calibrate_measurements(robot, data, model=name, force=True)
        seconds = time.perf_counter() - t0
        chosen = calibration.selection.chosen if calibration.selection else name
        model = CalibratedModel.from_result(calibration.result, chosen, residual_gp=calibration.residual_gp)
        out[name] = rms(model.positions_mm(q_val) - truth)
        if name == "auto":
            out["auto_chose"], out["auto_s"] = chosen, seconds
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=positive_int, default=3)
    p.add_argument("--noise-mm", type=float, default=0.5)
    p.add_argument("--json-out", type=Path)
    args = p.parse_args(argv)
    rows = []
    for coupling_mrad in (0.0, 1.0, 3.0):
        for seed in range(args.seeds):
            robot, data, q_val, truth = twin(seed, coupling_mrad, args.noise_mm)
            rows.append({"coupling_mrad_per_rad": coupling_mrad, "seed": seed,
                         **heldout_rms(robot, data, q_val, truth)})
    names = MODELS_COMPARED
    lines = ["coupling  seed  " + "  ".join(f"{n:>18}" for n in names) + "  auto chose",
             *(f"{r['coupling_mrad_per_rad']:8.1f}  {r['seed']:4d}  "
               + "  ".join(f"{r[n]:18.4f}" for n in names) + f"  {r['auto_chose']} ({r['auto_s']:.1f} s)"
               for r in rows)]
    emit({"benchmark": "couplings", "noise_mm": args.noise_mm, "rows": rows, "environment": environment()},
         "held-out RMS against the true arm, mm\n" + "\n".join(lines), args.json_out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
