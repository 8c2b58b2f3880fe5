"""Measurement models against finite differences of their own residuals, and the contract."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from identification.data import MeasurementSet
from identification.error_model import ErrorModel
from identification.estimation import Registration
from identification.measurements import (
    MEASUREMENT_MODELS,
    PointMeasurement,
    PoseMeasurement,
    measurement_model,
)
from identification.simulation import random_errors
from ta40_pin import load_ta40
from ta40_pin.robots import load_robot_by_name


def _pose_data(em, x, registration, q, rng, noise_mm=0.0, noise_rad=0.0):
    placements = em.placements(x, q)
    noise = rng.normal(0, noise_mm, (len(q), 3)) if noise_mm > 0 else 0.0
    positions = registration.apply(placements[:, :3, 3]) + noise
    quats = []
    for t in placements:
        rotation = registration.rotation @ t[:3, :3] @ pin.exp3(rng.normal(0, noise_rad, 3) * (noise_rad > 0))
        c = pin.Quaternion(rotation).coeffs()  # x, y, z, w
        quats.append(c / np.linalg.norm(c))
    return MeasurementSet(q, positions, "<pose>", orientations_xyzw=np.array(quats))


@pytest.fixture(scope="module", params=["ta40", "panda"])
def setting(request):
    robot = load_robot_by_name(request.param)
    em = ErrorModel(robot)
    rng = np.random.default_rng(3)
    x = random_errors(em, rng)
    registration = Registration(pin.exp3(rng.normal(size=3)), rng.normal(0, 1000, 3))
    q = em.random_configurations(6, seed=4)
    return em, x, registration, q, rng


@pytest.mark.parametrize("kind", list(MEASUREMENT_MODELS))
def test_residual_jacobian_matches_finite_differences(setting, kind):
    """Central differences of the residual in every generalized error, at a perturbed arm
    observed with a noisy instrument (the pose residual is the SO(3) log of the error)."""
    em, x, registration, q, rng = setting
    truth = random_errors(em, rng)
    data = _pose_data(em, truth, registration, q, rng, noise_mm=0.1, noise_rad=1e-3)
    model = measurement_model(kind)
    lin = model.linearize(em, x, np.zeros(0), registration, data)
    assert lin.residual.shape == (len(q), model.rows)
    steps = np.where(np.arange(em.n_parameters) % 6 < 3, 1e-4, 1e-7)
    for j in range(em.n_parameters):
        dx = np.zeros(em.n_parameters)
        dx[j] = steps[j]
        plus = model.linearize(em, x + dx, np.zeros(0), registration, data).residual
        minus = model.linearize(em, x - dx, np.zeros(0), registration, data).residual
        fd = (plus - minus) / (2 * steps[j])
        np.testing.assert_allclose(lin.arm_jacobian[:, :, j], fd, atol=1e-6 * max(1.0, np.abs(fd).max()),
                                   err_msg=f"{kind} {em.names[j]}")


def test_point_residual_is_zero_at_the_true_arm_and_instrument(setting):
    em, x, registration, q, rng = setting
    data = MeasurementSet(q, registration.apply(em.positions_mm(x, q)))
    lin = PointMeasurement().linearize(em, x, np.zeros(0), registration, data)
    assert np.abs(lin.residual).max() < 1e-9


def test_pose_residual_is_zero_at_the_true_arm_and_instrument(setting):
    em, x, registration, q, rng = setting
    data = _pose_data(em, x, registration, q, rng)
    lin = PoseMeasurement().linearize(em, x, np.zeros(0), registration, data)
    assert np.abs(lin.residual).max() < 1e-9


def test_pose_whitening_divides_by_the_stated_noise():
    em = ErrorModel(load_ta40())
    q = em.random_configurations(3, seed=1)
    data = MeasurementSet(q, np.zeros((3, 3)), orientations_xyzw=np.tile([0.0, 0.0, 0.0, 1.0], (3, 1)))
    w = PoseMeasurement(position_noise_mm=0.1, rotation_noise_rad=0.002).whitening(data)
    np.testing.assert_allclose(np.diag(w[0]), [10, 10, 10, 500, 500, 500])


def test_unknown_measurements_are_named():
    with pytest.raises(Exception, match="unknown measurement 'camera'; known: point, pose"):
        measurement_model("camera")
    assert isinstance(measurement_model("position"), PointMeasurement)


def test_a_quaternion_that_is_not_normalised_is_refused_with_its_row():
    with pytest.raises(Exception, match="data row 2 is not a unit quaternion"):
        MeasurementSet(np.zeros((2, 6)), np.zeros((2, 3)),
                       orientations_xyzw=np.array([[0, 0, 0, 1.0], [0, 0, 0, 2.0]]))
