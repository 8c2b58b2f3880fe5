"""Measurement models against finite differences of their own residuals, and the contract."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from identification.data import MeasurementSet
from identification.estimation import Registration
from identification.instruments import (
    PointMeasurement,
    PoseMeasurement,
    measurement_model,
)
from identification.kinematic_errors import ErrorModel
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
    return MeasurementSet.poses(q, positions, np.array(quats), "<pose>")


@pytest.fixture(scope="module", params=["ta40", "panda"])
def setting(request):
    robot = load_robot_by_name(request.param)
    em = ErrorModel(robot)
    rng = np.random.default_rng(3)
    x = random_errors(em, rng)
    registration = Registration(pin.exp3(rng.normal(size=3)), rng.normal(0, 1000, 3))
    q = em.random_configurations(6, seed=4)
    return em, x, registration, q, rng


@pytest.mark.parametrize("kind", ["point", "pose"])  # the others: tests/test_instruments.py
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
    data = MeasurementSet.poses(q, np.zeros((3, 3)), np.tile([0.0, 0.0, 0.0, 1.0], (3, 1)))
    w = PoseMeasurement(position_noise_mm=0.1, rotation_noise_rad=0.002).whitening(data)
    np.testing.assert_allclose(np.diag(w[0]), [10, 10, 10, 500, 500, 500])


def test_unknown_measurements_are_named():
    with pytest.raises(Exception, match="unknown measurement 'sonar'; known: point, pose, reflectors"):
        measurement_model("sonar")
    assert isinstance(measurement_model("position"), PointMeasurement)


def test_a_quaternion_that_is_not_normalised_is_refused_with_its_row():
    with pytest.raises(Exception, match="data row 2 is not a unit quaternion"):
        MeasurementSet.poses(np.zeros((2, 6)), np.zeros((2, 3)), np.array([[0, 0, 0, 1.0], [0, 0, 0, 2.0]]))


# ---- full-pose calibration through the contract ------------------------------------------------

def _held_out_rms(result, ex):
    return float(np.sqrt(np.mean(np.sum((result.predict_mm(ex.heldout.q_rad) - ex.heldout_true_mm) ** 2, 1))))


def test_full_pose_identifies_30_ta40_parameters_and_recovers_them_from_noise_free_data():
    from identification.simulation import simulate
    from identification.workflow import calibrate_measurements

    em = ErrorModel(load_ta40())
    ex = simulate(em, n_poses=40, n_heldout=50, noise_mm=0.0, seed=5, measurement="pose",
                  rotation_noise_deg=0.0)
    calibration = calibrate_measurements(em.robot, ex.calibration, reject_outliers=False, model="geometric")
    result = calibration.result
    assert result.identifiable.count == 30 and result.converged
    assert _held_out_rms(result, ex) < 1e-6
    assert np.abs(result.residuals).max() < 1e-9  # orientation rows too


def test_full_pose_accuracy_is_at_the_cramer_rao_level():
    """Over seeds, the mean squared held-out error against the truth over its Cramer-Rao
    prediction sigma^2 tr(J_v C J_v^T) (the stated noise, exact here) lies inside the central
    99.8% of its chi-square spread: every held-out pose shares one estimation error, so the
    degrees of freedom are those of that error, (tr A)^2 / tr(A^2) per seed, A = C^1/2 M C^1/2,
    M the mean J_v^T J_v over the held-out poses."""
    import scipy.stats

    from identification.simulation import simulate
    from identification.workflow import calibrate_measurements

    em = ErrorModel(load_ta40())
    squared, predicted, dof = 0.0, 0.0, 0.0
    for seed in range(6):
        ex = simulate(em, n_poses=60, n_heldout=200, noise_mm=0.05, seed=seed, measurement="pose")
        result = calibrate_measurements(em.robot, ex.calibration, reject_outliers=False,
                                        model="geometric").result
        squared += _held_out_rms(result, ex) ** 2
        cov = result.covariance / result.noise_scale**2  # the stated noise model, s = 1
        jac = em.jacobian(result.x, ex.heldout.q_rad, columns=result.identifiable.indices)
        rotated = np.einsum("ij,njp->nip", result.registration.rotation, jac)
        m = np.einsum("nip,niq->pq", rotated, rotated) / len(rotated)
        root = np.linalg.cholesky(cov + 1e-30 * np.eye(len(cov)))
        a = root.T @ m @ root
        predicted += np.trace(a)
        dof += np.trace(a) ** 2 / np.trace(a @ a)
    ratio = squared / predicted
    low, high = scipy.stats.chi2.ppf([0.001, 0.999], dof) / dof
    assert low < ratio < high, (ratio, low, high, dof)


def test_blunders_in_full_pose_data_are_found():
    from identification.simulation import simulate
    from identification.workflow import calibrate_measurements

    em = ErrorModel(load_ta40())
    ex = simulate(em, n_poses=80, n_heldout=1, noise_mm=0.05, seed=3, measurement="pose")
    positions = ex.calibration.positions_mm.copy()
    positions[[4, 50]] += [[5.0, 0, 0], [0, -8.0, 0]]
    data = MeasurementSet.poses(ex.calibration.q_rad, positions, ex.calibration.orientations_xyzw,
                                "blunders.csv")
    calibration = calibrate_measurements(em.robot, data, model="geometric")
    assert [o.row for o in calibration.outliers] == [5, 51]


def test_a_pose_csv_round_trips_and_a_bad_quaternion_names_its_row(tmp_path):
    from identification.data import read_measurements, write_measurements
    from identification.simulation import simulate

    em = ErrorModel(load_ta40())
    ex = simulate(em, n_poses=5, n_heldout=1, seed=1, measurement="pose")
    write_measurements(tmp_path / "p.csv", ex.calibration)
    back = read_measurements(tmp_path / "p.csv", 6)
    assert back.measurement_kind == "pose"
    np.testing.assert_allclose(back.orientations_xyzw, ex.calibration.orientations_xyzw, atol=1e-15)
    lines = (tmp_path / "p.csv").read_text().splitlines()
    cells = lines[4].split(",")
    cells[-1] = repr(float(cells[-1]) + 0.5)
    lines[4] = ",".join(cells)
    (tmp_path / "bad.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(Exception, match=r"bad.csv, line 5, column qw: the quaternion qx,qy,qz,qw of "
                                        r"data row 4 has norm .*, not 1"):
        read_measurements(tmp_path / "bad.csv", 6)


def test_plain_rows_take_the_fast_path_and_every_other_row_the_checked_one(tmp_path):
    from identification.data import _plain_row, read_measurements

    plain = _plain_row(9)
    rows = ["0,0.1,-0.2,.3,4.,5e-1,1000, 2000 ,3e3", "1,2,3,4,5,6,7,8,9"]
    assert all(plain.fullmatch(r) for r in rows)
    bad = ("1,2,3,4,5,6,7,8", "1,2,3,4,5,6,7,8,nan", "1_0,2,3,4,5,6,7,8,9")
    assert not any(plain.fullmatch(r) for r in bad)
    path = tmp_path / "m.csv"
    path.write_text("q1,q2,q3,q4,q5,q6,x,y,z\n" + "\n".join(rows) + "\n")
    data = read_measurements(path, 6)
    assert data.q_rad[0].tolist() == [0.0, 0.1, -0.2, 0.3, 4.0, 0.5]
    assert data.positions_mm.tolist() == [[1000.0, 2000.0, 3000.0], [7.0, 8.0, 9.0]]
