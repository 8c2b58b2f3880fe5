"""``--model auto`` for instruments with parameters of their own (reflectors, planes, a
camera): the cross-validation in each instrument's unit, per reading seen, and the choice
of a joint-term model when the arm has such errors."""

from __future__ import annotations

import numpy as np

from identification.data import MeasurementSet
from identification.error_model import ErrorModel
from identification.measurements import CameraIntrinsics, CameraMeasurement
from identification.metrics import rms
from identification.record import CalibrationRecord
from identification.simulation import (
    joint_deflections,
    simulate,
    simulate_camera,
    simulate_planes,
    simulate_reflectors,
)
from identification.workflow import calibrate_measurements, load_robot

OFFSETS_MM = [[80.0, 0.0, 40.0], [-40.0, 70.0, 40.0], [-40.0, -70.0, 40.0]]


def test_auto_keeps_geometric_for_a_geometric_arm_through_every_instrument():
    """Each CV value is the RMS distance of a held-out reading: about sqrt(3) x 0.05 mm for a
    reflector (unseen ones count for nothing), sqrt(2) x 0.5 px for a pixel, 0.01 mm and a
    little for a plane touch."""
    robot = load_robot()
    em = ErrorModel(robot)
    intrinsics = CameraIntrinsics.ideal(1200.0, 1280, 960)
    reflectors = simulate_reflectors(em, OFFSETS_MM, 100, 1, noise=0.05, seed=1)
    planes = simulate_planes(em, 3, 34, 1, noise_mm=0.01, seed=1)
    camera = simulate_camera(em, OFFSETS_MM[:2], intrinsics, 100, 1, pixel_noise_px=0.5, seed=1)
    cases = {
        "reflectors": (reflectors.calibration, None, (0.08, 0.11), "mm"),
        "planes": (planes.calibration, None, (0.01, 0.02), "mm"),
        "camera": (camera.calibration, CameraMeasurement(intrinsics, 2, 0.5), (0.68, 0.9), "px"),
    }
    for kind, (data, measurement, band, unit) in cases.items():
        calibration = calibrate_measurements(robot, data, measurement=measurement, model="auto")
        selection = calibration.selection
        assert selection is not None and selection.chosen == "geometric", (kind, selection)
        assert selection.unit == unit
        cv = selection.candidate("geometric").cv_rms
        assert band[0] < cv < band[1], (kind, cv)
        assert not any("--model auto chose geometric" in w for w in calibration.warnings)
        assert CalibrationRecord.from_calibration(robot, calibration).model.unit == unit


def _compliant_reflectors(seed: int, n_poses: int):
    """A TA-40 sagging under gravity (1.5 mm RMS at the tool), seen through two reflectors at
    0.05 mm: readings from the true arm's placements at its bent joints, p + R o_j."""
    em = ErrorModel(load_robot())
    twin = simulate(em, n_poses=n_poses, n_heldout=200, noise_mm=0.0, seed=seed, deflection_mm=1.5)
    offsets = np.array(OFFSETS_MM[:2])
    rng = np.random.default_rng([seed, 7])

    def readings(q: np.ndarray, noise_mm: float) -> np.ndarray:
        bent = q + joint_deflections(em, q, twin.compliance_rad_per_nm)
        tool = em.placements(twin.true_x, bent)
        exact = np.concatenate([twin.instrument.apply(tool[:, :3, 3] + tool[:, :3, :3] @ o) for o in offsets],
                               axis=1)
        return exact + rng.normal(0.0, noise_mm, exact.shape)

    def data(q: np.ndarray, noise_mm: float, source: str) -> MeasurementSet:
        return MeasurementSet(q, np.full((len(q), 3), np.nan), source, readings=readings(q, noise_mm),
                              kind="reflectors")

    return (data(twin.calibration.q_rad, 0.05, "<compliant reflectors>"),
            data(twin.heldout.q_rad, 0.0, "<compliant reflectors, noise-free held-out>"))


def test_auto_takes_the_compliance_of_a_sagging_arm_seen_through_reflectors():
    robot = load_robot()
    calibration_data, heldout = _compliant_reflectors(seed=2, n_poses=150)
    auto = calibrate_measurements(robot, calibration_data, model="auto")
    geometric = calibrate_measurements(robot, calibration_data, model="geometric")
    assert auto.selection is not None and auto.selection.chosen in ("compliance", "full"), auto.selection
    errors = {name: rms((c.result.predict_observations(heldout) - heldout.readings).reshape(-1, 3))
              for name, c in (("auto", auto), ("geometric", geometric))}
    assert errors["auto"] < 0.3 * errors["geometric"], errors
    # the reflector offsets are estimated with the joint terms, as with the geometric model
    assert len(auto.result.instrument) == 6 and np.all(np.isfinite(auto.result.instrument_std))
