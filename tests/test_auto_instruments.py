"""``--model auto`` for instruments with parameters of their own (reflectors, planes, a
camera): the cross-validation in each instrument's unit, per reading seen, and the choice
of a joint-term model when the arm has such errors."""

from __future__ import annotations

import numpy as np

from identification.data import MeasurementSet
from identification.instruments import CameraIntrinsics, CameraMeasurement
from identification.kinematic_errors import ErrorModel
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
        return MeasurementSet(q, readings(q, noise_mm), source, kind="reflectors")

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


def test_a_reflector_on_the_tool_point_bends_under_each_rows_payload_as_the_point_does():
    """A second formulation of the payload's path through an instrument: one reflector at
    zero offset is the tool point, so with a compliance model and a per-row payload_kg its
    predictions and Jacobian equal the point measurement's (they ignored the payload)."""
    from identification.estimation import Registration
    from identification.instruments import PointMeasurement, ReflectorsMeasurement
    from identification.terms import Payload, error_model_for

    robot = load_robot()
    em = error_model_for(robot, "compliance", Payload(20.0, (0.0, 0.0, 0.1)), masses="lumped")
    rng = np.random.default_rng(4)
    x = np.r_[rng.normal(0.0, 1e-3, em.n_geometric), np.full(em.n_parameters - em.n_geometric, 2e-5)]
    q = em.random_configurations(30, 2)
    payload = rng.uniform(0.0, 150.0, len(q))
    registration = Registration(np.eye(3), np.zeros(3))
    point_data = MeasurementSet(q, np.zeros((len(q), 3)), payload_kg=payload)
    reflector_data = MeasurementSet(q, np.zeros((len(q), 3)), kind="reflectors", payload_kg=payload)
    point = PointMeasurement().linearize(em, x, np.zeros(0), registration, point_data)
    reflector = ReflectorsMeasurement(1).linearize(em, x, np.zeros(3), registration, reflector_data)
    np.testing.assert_allclose(reflector.predicted, point.predicted, atol=1e-9)
    np.testing.assert_allclose(reflector.arm_jacobian, point.arm_jacobian, atol=1e-9)
    no_payload = MeasurementSet(q, np.zeros((len(q), 3)), kind="reflectors")
    without = ReflectorsMeasurement(1).linearize(em, x, np.zeros(3), registration, no_payload)
    assert np.abs(without.predicted - point.predicted).max() > 0.1  # the payload moves the tool (mm)
