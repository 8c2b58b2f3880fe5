"""Instruments: the same simulated TA-40 measured by each, with realistic noise for each.

Per instrument, over ``--seeds`` random arms (errors ~1 mm / 0.2 deg, instrument 2-3 m
away, 100 calibration poses, 200 held-out poses):

* identifiable count: the arm's parameters (+ the instrument's own);
* held-out position RMS against the noise-free truth, and the Cramer-Rao prediction of
  each fit (its covariance, arm and instrument parameters together, the same weights as
  the fit): their ratio should be ~1;
* ``tracker, calibrate``: the tracker case through ``calibrate_measurements`` (geometric),
  whose on-axis check (:mod:`identification.onaxis`) restores the last axis's tilts when the
  data see them (how many seeds: the JSON's ``seeds_with_tilts_restored``);
* poses needed for 0.1 mm: the Cramer-Rao RMS falls as 1 / sqrt(N), so
  N_0.1 = N (RMS_CR / 0.1 mm)^2, but never fewer than the equations the parameters need.

Instruments and noise: ``point`` (one reflector, 0.05 mm per coordinate, equal weights);
``tracker`` (one reflector, a tracker's 0.01 mm along the beam and 5 urad across it,
weighted by the same noise model); ``tracker, off axis`` (the same, with the reflector
80 mm off the last joint's axis); ``pose`` (0.05 mm and 0.01 deg, weighted); ``3
reflectors`` (0.05 mm, each seen in 90% of the poses, offsets estimated); ``3 planes``
(touches of three planes, 0.01 mm probe noise along the normal, 34 touches each; the
position check is up to the best-fit similarity, since planes fix neither the frame nor
the scale, and its Cramer-Rao value has those 7 directions projected out); ``camera``
(one camera 4 m away, 1200 px focal length, 0.5 px noise, 2 targets; held-out in pixels,
with the position accuracy it implies in the camera frame: across the view (x, y) and
along it (depth z), from the fit's covariance).

The bundled TA-40 tool point is on the last joint's axis, where the last frame's tilts
are eliminated (rule 4 of :mod:`identification.redundancy`): exact at the nominal arm,
but a true arm whose tool point is ~1 mm off the axis keeps tilt x lever errors of a few
micrometres that no kept parameter holds. At 0.05 mm noise that is invisible; at a
tracker's 0.01 mm it is the largest error left, and the held-out RMS exceeds the
Cramer-Rao value (ratio ~1.3). Off the axis (27 parameters, no approximation) the same
weights give a ratio ~1: the weights match the noise.

    python benchmarks/bench_instruments.py [--seeds 12] [--json-out PATH]
"""

from __future__ import annotations

import math
import time

import numpy as np
from _common import environment, seeds_main

from identification.data import MeasurementSet
from identification.estimation import fit_data, register_similarity
from identification.instruments import PointMeasurement, PoseMeasurement, TrackerNoise
from identification.kinematic_errors import ErrorModel
from identification.metrics import rms
from identification.simulation import simulate, simulate_reflectors
from identification.workflow import calibrate_measurements, load_robot

OFFSETS_MM = [[80.0, 0.0, 40.0], [-40.0, 70.0, 40.0], [-40.0, -70.0, 40.0]]
POSES, HELDOUT = 100, 200


def _rms(predicted: np.ndarray, truth: np.ndarray) -> float:
    "RMS of the per-point distance over the seen points (NaN: unseen)."
    d = (predicted - truth).reshape(-1, 3)
    return rms(d[np.isfinite(d).all(axis=1)])


def _camera_accuracy(result, data) -> dict:
    """RMS over the held-out targets of the Cramer-Rao std of their position in the camera
    frame, per axis (mm): x, y across the view, z (depth) along it."""
    model, em = result.measurement, result.error_model
    points, arm, inst = model._targets._jacobians(em, result.x, result.instrument, data.q_rad,
                                                   result.registration.rotation, result.identifiable.indices)
    jac = np.concatenate([arm, inst], axis=2).reshape(len(data), -1, 3, arm.shape[2] + inst.shape[2])
    variance = np.einsum("nkip,pq,nkiq->nki", jac, result.joint_covariance, jac)
    std = np.sqrt(variance.reshape(-1, 3).mean(axis=0))
    return {"x_mm": float(std[0]), "y_mm": float(std[1]), "depth_mm": float(std[2])}


def _case(em: ErrorModel, name: str, seed: int) -> dict:
    start = time.perf_counter()
    extra: dict = {}
    if name == "tracker, off axis":
        import pinocchio as pin

        em = ErrorModel(em.robot.with_tool("tool", pin.SE3(np.eye(3), np.array([0.08, 0.0, 0.04])), "target"))
    if name == "3 planes":
        from identification.simulation import simulate_planes

        ex_pl = simulate_planes(em, 3, POSES // 3 + 1, HELDOUT, noise_mm=0.01, seed=seed)
        result, _ = fit_data(em, ex_pl.calibration)
        predicted_mm = result.predict_mm(ex_pl.heldout.q_rad)
        registration, scale = register_similarity(predicted_mm, ex_pl.heldout_true)
        moved = scale * predicted_mm @ registration.rotation.T + registration.translation_mm
        achieved = _rms(moved, ex_pl.heldout_true)
        predicted = result.predicted_rms_mm(ex_pl.heldout.q_rad, up_to_similarity=True)
    elif name == "camera":
        from identification.instruments import CameraIntrinsics, CameraMeasurement
        from identification.simulation import simulate_camera

        intrinsics = CameraIntrinsics.ideal(1200.0, 1280, 960)
        ex_c = simulate_camera(em, OFFSETS_MM[:2], intrinsics, POSES, HELDOUT, pixel_noise_px=0.5, seed=seed)
        result, _ = fit_data(em, ex_c.calibration, CameraMeasurement(intrinsics, 2, 0.5))
        d = (result.predict_observations(ex_c.heldout) - ex_c.heldout_true).reshape(HELDOUT, -1, 2)
        d = d.reshape(-1, 2)
        achieved = rms(d[np.isfinite(d).all(axis=1)])
        predicted = result.predicted_observation_rms(ex_c.heldout)
        extra = {"unit": "px", **_camera_accuracy(result, ex_c.heldout)}
    elif name == "3 reflectors":
        ex = simulate_reflectors(em, OFFSETS_MM, POSES, HELDOUT, noise=0.05, seed=seed)
        result, _ = fit_data(em, ex.calibration)
        achieved = _rms(result.predict_observations(ex.heldout), ex.heldout_true)
        predicted = result.predicted_observation_rms(ex.heldout)
    else:
        kind = "pose" if name == "pose" else "point"
        tracker = name.startswith("tracker")
        ex_p = simulate(em, POSES, HELDOUT, noise_mm=0.0 if tracker else 0.05, seed=seed,
                        measurement=kind, rotation_noise_deg=0.01)
        data, model = ex_p.calibration, PointMeasurement()
        if tracker:
            noise = TrackerNoise(0.01, 5.0)
            noisy = data.positions_mm + noise.sample(data.positions_mm, np.random.default_rng([seed, 9]))
            data, model = MeasurementSet(data.q_rad, noisy), PointMeasurement(noise)
        elif name == "pose":
            model = PoseMeasurement(0.05, math.radians(0.01))
        if name == "tracker, calibrate":  # the pipeline: its on-axis check may restore the tilts
            result = calibrate_measurements(em.robot, data, measurement=model, model="geometric").result
            extra = {"tilts_restored": result.identifiable.count > 25}
        else:
            result, _ = fit_data(em, data, model)
        achieved = _rms(result.predict_mm(ex_p.heldout.q_rad), ex_p.heldout_true_mm)
        predicted = result.predicted_rms_mm(ex_p.heldout.q_rad)
    n_unknowns = result.identifiable.count + len(result.instrument)
    minimum = n_unknowns // result.measurement.rows + 1
    if name == "camera":  # 0.1 mm is a position; a camera's accuracy is the table's x, y, depth
        minimum = 0
    return {
        "instrument": name, "seed": seed, "arm_parameters": result.identifiable.count,
        "instrument_parameters": len(result.instrument), "heldout_rms_mm": achieved,
        "cramer_rao_rms_mm": predicted, "ratio": achieved / predicted,
        "poses_for_0.1_mm": max(minimum, math.ceil(POSES * (predicted / 0.1) ** 2)),
        "noise_scale": result.noise_scale, "seconds": time.perf_counter() - start, **extra,
    }


INSTRUMENTS = ("point", "tracker", "tracker, calibrate", "tracker, off axis", "pose", "3 reflectors",
               "3 planes", "camera")


def run(seeds: int) -> dict:
    em = ErrorModel(load_robot())
    rows = [_case(em, name, seed) for name in INSTRUMENTS for seed in range(seeds)]
    summary = []
    for name in INSTRUMENTS:
        mine = [r for r in rows if r["instrument"] == name]
        achieved = rms(np.array([r["heldout_rms_mm"] for r in mine]))
        predicted = rms(np.array([r["cramer_rao_rms_mm"] for r in mine]))
        summary.append({"instrument": name, "arm_parameters": mine[0]["arm_parameters"],
                        "instrument_parameters": mine[0]["instrument_parameters"],
                        "heldout_rms_mm": achieved, "cramer_rao_rms_mm": predicted,
                        "ratio": achieved / predicted,
                        "poses_for_0.1_mm": max(r["poses_for_0.1_mm"] for r in mine)})
        if name == "tracker, calibrate":
            summary[-1]["seeds_with_tilts_restored"] = sum(r["tilts_restored"] for r in mine)
        if name == "camera":
            summary[-1].update({"unit": "px", "poses_for_0.1_mm": None})
            for key in ("x_mm", "y_mm", "depth_mm"):
                summary[-1][key] = rms(np.array([r[key] for r in mine]))
    return {"benchmark": "instruments", "poses": POSES, "heldout": HELDOUT, "seeds": seeds,
            "summary": summary, "rows": rows, "environment": environment()}


def table(report: dict) -> str:
    lines = [f"{'instrument':<18} {'arm + inst':>9} {'held-out mm':>11} {'Cramer-Rao':>10} {'ratio':>6} "
             f"{'poses for 0.1 mm':>16}"]
    for s in report["summary"]:
        poses = "-" if s["poses_for_0.1_mm"] is None else s["poses_for_0.1_mm"]
        lines.append(f"{s['instrument']:<18} {s['arm_parameters']:>4} + {s['instrument_parameters']:<2} "
                     f"{s['heldout_rms_mm']:>11.4f} {s['cramer_rao_rms_mm']:>10.4f} {s['ratio']:>6.3f} "
                     f"{poses:>16}" + ("  (px)" if s.get("unit") == "px" else ""))
        if s.get("unit") == "px":
            lines.append(f"{'':<17} camera-frame accuracy implied: x {s['x_mm']:.4f} mm, "
                         f"y {s['y_mm']:.4f} mm, depth {s['depth_mm']:.4f} mm (depth is the weak axis)")
    lines.append(f"RMS over {report['seeds']} seeds, {report['poses']} calibration poses each")
    return "\n".join(lines)


def main() -> None:
    seeds_main(__doc__.splitlines()[0], run, table, seeds=12)


if __name__ == "__main__":
    main()
