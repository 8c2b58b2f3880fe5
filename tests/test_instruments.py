"""Instruments with parameters of their own, through the measurement-model contract:
several reflectors (offsets estimated, unseen entries masked), mixed pose rows, and the
tracker's weighted noise model. Each: Jacobians against finite differences, rules against
rank, injected errors recovered from noise-free data, the Cramer-Rao level with noise."""

from __future__ import annotations

import re

import numpy as np
import pinocchio as pin
import pytest

from identification.data import MeasurementSet, read_measurements, write_measurements
from identification.estimation import Registration, fit_data
from identification.instruments import (
    PointMeasurement,
    ReflectorsMeasurement,
    TrackerNoise,
    measurement_for,
    parse_noise_model,
)
from identification.kinematic_errors import ErrorModel
from identification.redundancy import analytical_elimination, numerical_elimination
from identification.simulation import random_errors, simulate, simulate_reflectors
from ta40_pin import load_ta40
from ta40_pin.errors import CalibrationError
from ta40_pin.robots import load_robot_by_name

OFFSETS_MM = [[80.0, 0.0, 40.0], [-40.0, 70.0, 40.0], [-40.0, -70.0, 40.0]]


@pytest.fixture(scope="module")
def em():
    return ErrorModel(load_ta40())


def _held_out_rms(predicted, truth):
    """RMS over seen points of the per-point distance, (N, 3k) with NaN where unseen."""
    d = (predicted - truth).reshape(len(truth), -1, 3)
    return float(np.sqrt(np.nanmean(np.sum(d**2, axis=2))))


# ---- several reflectors ----------------------------------------------------------------------

def _assert_jacobians_are_central_differences(model, em, x, instrument, registration, data, arm_rtol,
                                              instrument_steps, instrument_atol, instrument_relative=False):
    """The model's arm Jacobian (steps 1e-4 mm, 1e-7 rad; tolerance ``arm_rtol`` of the largest
    difference, at least of 1) and instrument Jacobian (``instrument_steps``) against central
    differences of its residual; the linearisation."""
    lin = model.linearize(em, x, instrument, registration, data)

    def difference(dx, di, step):
        plus = model.linearize(em, x + dx, instrument + di, registration, data).residual
        minus = model.linearize(em, x - dx, instrument - di, registration, data).residual
        return (plus - minus) / (2 * step)

    steps = np.where(np.arange(em.n_parameters) % 6 < 3, 1e-4, 1e-7)
    no_instrument = np.zeros(len(instrument))
    for j in range(em.n_parameters):
        dx = np.zeros(em.n_parameters)
        dx[j] = steps[j]
        fd = difference(dx, no_instrument, steps[j])
        np.testing.assert_allclose(lin.arm_jacobian[:, :, j], fd, atol=arm_rtol * max(1.0, np.abs(fd).max()))
    for j, step in enumerate(instrument_steps):
        di = np.zeros(len(instrument))
        di[j] = step
        fd = difference(np.zeros(em.n_parameters), di, step)
        scale = max(1.0, np.abs(fd).max()) if instrument_relative else 1.0
        np.testing.assert_allclose(lin.instrument_jacobian[:, :, j], fd, atol=instrument_atol * scale)
    return lin


@pytest.mark.parametrize("robot_name", ["ta40", "panda"])
def test_reflector_jacobians_match_finite_differences(robot_name):
    """Arm columns and offset columns, at a perturbed arm, with one reflector hidden."""
    em = ErrorModel(load_robot_by_name(robot_name))
    rng = np.random.default_rng(2)
    x = random_errors(em, rng)
    ex = simulate_reflectors(em, OFFSETS_MM, 6, 1, noise=0.1, seed=3, visible=0.7)
    model = measurement_for(em, ex.calibration)
    registration = Registration(pin.exp3(rng.normal(size=3)), rng.normal(0, 1000, 3))
    offsets = np.asarray(OFFSETS_MM).ravel() + rng.normal(0, 5, 9)
    lin = _assert_jacobians_are_central_differences(model, em, x, offsets, registration, ex.calibration,
                                                    1e-6, [1e-4] * 9, 1e-7)
    seen = model.mask(ex.calibration)
    assert not seen.all() and np.all(lin.residual[~seen] == 0)


@pytest.mark.parametrize("robot_name", ["ta40", "ur5", "panda"])
@pytest.mark.parametrize("count", [1, 2, 3])
def test_reflector_rules_agree_with_the_numerical_rank(robot_name, count):
    """Frame n's six errors go into the offsets: 4R + 2P + 6 - 6 arm parameters, by rule and
    by the rank of the arm's columns with the offsets' projected out."""
    em = ErrorModel(load_robot_by_name(robot_name))
    model = ReflectorsMeasurement(count)
    rules = analytical_elimination(em, model)
    numeric = numerical_elimination(em, model)
    n_revolute = em.joint_types.count("revolute")
    assert rules.count == numeric.count == 4 * n_revolute + 2 * (em.n_joints - n_revolute)
    # the kept columns reproduce the effect of any full error vector (offsets free)
    q = em.random_configurations(60, seed=1)
    jac = model.design_jacobian(em, q).reshape(-1, em.n_parameters)
    inst = model.design_instrument_jacobian(em, q).reshape(len(jac), -1)
    kept = np.hstack([jac[:, list(rules.indices)], inst])
    full = jac @ np.random.default_rng(0).normal(size=em.n_parameters)
    fit, *_ = np.linalg.lstsq(kept, full, rcond=None)
    assert np.linalg.norm(kept @ fit - full) < 1e-8 * np.linalg.norm(full)


def test_ta40_with_three_reflectors_identifies_24_arm_parameters_and_9_offsets(em):
    point = analytical_elimination(em, "point")
    rules = analytical_elimination(em, ReflectorsMeasurement(3))
    assert (point.count, rules.count, len(ReflectorsMeasurement(3).instrument_layout)) == (25, 24, 9)
    # the tilts of the last joint that a point on its axis cannot see are identified
    last = em.n_joints - 1
    assert f"frame{last}.rot_x" not in point.names and f"frame{last}.rot_x" in rules.names


def test_reflectors_noise_free_recover_the_arm_and_the_offsets(em):
    """Held-out readings to 1e-6 mm, and each offset the true reflector seen from the
    identified tool frame (the offsets absorb the tool frame's errors): the same at every
    pose."""
    ex = simulate_reflectors(em, OFFSETS_MM, 60, 50, noise=0.0, seed=4, visible=0.8)
    result, _ = fit_data(em, ex.calibration)
    assert result.converged and result.identifiable.count == 24
    assert _held_out_rms(result.predict_observations(ex.heldout), ex.heldout_true) < 1e-6
    q = em.random_configurations(5, seed=8)
    identified, true = em.placements(result.x, q), em.placements(ex.true_x, q)
    for t_hat, t_true in zip(identified, true):
        reflectors = ex.instrument.apply(t_true[:3, 3] + np.asarray(OFFSETS_MM) @ t_true[:3, :3].T)
        in_base = (reflectors - result.registration.translation_mm) @ result.registration.rotation
        seen_from_tool = (in_base - t_hat[:3, 3]) @ t_hat[:3, :3]
        np.testing.assert_allclose(result.instrument, seen_from_tool.ravel(), atol=1e-6)


def test_reflectors_with_noise_reach_the_cramer_rao_level(em):
    """Held-out RMS over 10 seeds against the Cramer-Rao prediction of each fit, and the
    estimated noise against the true one."""
    ratios, sigmas = [], []
    for seed in range(10):
        ex = simulate_reflectors(em, OFFSETS_MM, 80, 150, noise=0.02, seed=seed)
        result, _ = fit_data(em, ex.calibration)
        achieved = _held_out_rms(result.predict_observations(ex.heldout), ex.heldout_true)
        ratios.append(achieved / result.predicted_observation_rms(ex.heldout))
        sigmas.append(result.sigma_mm)
    assert 0.75 < np.mean(ratios) < 1.25, ratios
    assert abs(np.mean(sigmas) / 0.02 - 1) < 0.05


def test_reflector_offsets_have_an_uncertainty_that_matches_their_scatter(em):
    """The offsets' standard deviations against their spread over 12 noisy repetitions of
    one arm (same poses, new noise)."""
    estimates, stds = [], []
    base = simulate_reflectors(em, OFFSETS_MM, 60, 1, noise=0.0, seed=7)
    rng = np.random.default_rng(1)
    for _ in range(12):
        noisy = base.calibration.readings + rng.normal(0, 0.05, base.calibration.readings.shape)
        data = MeasurementSet(base.calibration.q_rad, noisy, kind="reflectors")
        result, _ = fit_data(em, data)
        estimates.append(result.instrument)
        stds.append(result.instrument_std)
    ratio = np.std(estimates, axis=0, ddof=1) / np.mean(stds, axis=0)
    assert 0.6 < np.mean(ratio) < 1.4, ratio


def test_reflector_csv_round_trip_with_unseen_cells(em, tmp_path):
    ex = simulate_reflectors(em, OFFSETS_MM, 10, 1, noise=0.01, seed=2, visible=0.6)
    write_measurements(tmp_path / "r.csv", ex.calibration)
    text = (tmp_path / "r.csv").read_text()
    assert text.splitlines()[0] == "q1,q2,q3,q4,q5,q6,x1,y1,z1,x2,y2,z2,x3,y3,z3"
    assert ",,," in text  # an unseen reflector: its three cells empty
    back = read_measurements(tmp_path / "r.csv", 6)
    assert back.kind == "reflectors" and back.measurement_kind == "reflectors"
    np.testing.assert_array_equal(np.isnan(back.readings), np.isnan(ex.calibration.readings))
    np.testing.assert_allclose(np.nan_to_num(back.readings), np.nan_to_num(ex.calibration.readings))


@pytest.mark.parametrize("row, message", [
    ("0,0,0,0,0,0,1,,3,4,5,6", "column y1: empty cell (data row 2) beside x1, z1"),
    ("0,0,0,0,0,0,,,,,,", "data row 2 saw no target"),
])
def test_a_reflector_file_with_partly_empty_cells_is_refused_with_row_and_column(tmp_path, row, message):
    path = tmp_path / "r.csv"
    path.write_text("q1,q2,q3,q4,q5,q6,x1,y1,z1,x2,y2,z2\n0,0,0,0,0,0,1,2,3,4,5,6\n" + row + "\n")
    with pytest.raises(CalibrationError, match=re.escape(message)):
        read_measurements(path, 6)


def test_reflectors_in_another_unit_are_refused_before_the_fit_with_the_flag_that_fixes_them(em, tmp_path):
    """The units test on each row's first reflector seen (offsets unknown, so a loose scale
    tolerance): centimetres and metres are named, --length-unit reads them; offsets of 200 mm
    on a Panda (the best-fit scale up to 12% off) are no unit."""
    from .test_cli import run

    ex = simulate_reflectors(em, OFFSETS_MM[:2], 60, 1, noise=0.05, seed=1)
    data = ex.calibration
    for unit, factor in (("cm", 10.0), ("m", 1000.0)):
        path = tmp_path / f"reflectors_{unit}.csv"
        scaled = MeasurementSet(data.q_rad, data.readings / factor, kind="reflectors")
        write_measurements(path, scaled)
        code, _, err = run("calibrate", path, "--out", tmp_path / f"out_{unit}", "--model", "geometric")
        assert code == 2 and f"--length-unit {unit}" in err and "column x1" in err and path.name in err, err
        assert not (tmp_path / f"out_{unit}").exists()
        code, _, err = run("calibrate", path, "--out", tmp_path / f"ok_{unit}", "--model", "geometric",
                           "--length-unit", unit)
        assert code == 0, err
    from identification.checks import check_measurements
    from identification.workflow import load_robot

    panda = ErrorModel(load_robot(*_panda()))
    for seed in range(5):
        far = simulate_reflectors(panda, [[200.0, 0.0, 100.0], [-150.0, 150.0, 50.0]], 60, 1, seed=seed)
        check_measurements(panda, far.calibration)  # no refusal


def _panda():
    robot = load_robot_by_name("panda")
    return robot.urdf, robot.tool_frame


# ---- full pose: mixed rows --------------------------------------------------------------------

def test_pose_rows_without_orientation_count_their_position_only(em, tmp_path):
    """Every other pose without orientation: noise-free recovery still exact, the missing
    rows masked, the file's empty cells read back as such."""
    from identification.workflow import calibrate_measurements

    ex = simulate(em, n_poses=40, n_heldout=30, noise_mm=0.0, seed=5, measurement="pose",
                  rotation_noise_deg=0.0)
    quats = ex.calibration.orientations_xyzw.copy()
    quats[::2] = np.nan
    data = MeasurementSet.poses(ex.calibration.q_rad, ex.calibration.positions_mm, quats)
    write_measurements(tmp_path / "mixed.csv", data)
    back = read_measurements(tmp_path / "mixed.csv", 6)
    assert np.isnan(back.orientations_xyzw[::2]).all() and np.isfinite(back.orientations_xyzw[1::2]).all()
    result = calibrate_measurements(em.robot, back, reject_outliers=False, model="geometric").result
    assert result.identifiable.count == 30 and result.converged
    assert np.abs(result.predict_mm(ex.heldout.q_rad) - ex.heldout_true_mm).max() < 1e-6
    assert int(result.observed.sum()) == 40 * 3 + 20 * 3


def test_a_partly_empty_quaternion_is_refused_with_its_row(tmp_path):
    path = tmp_path / "p.csv"
    path.write_text("q1,q2,q3,q4,q5,q6,x,y,z,qx,qy,qz,qw\n0,0,0,0,0,0,1,2,3,0,0,0,1\n"
                    "0,0,0,0,0,0,1,2,3,,0,0,1\n")
    with pytest.raises(CalibrationError, match="line 3, column qx: empty cell \\(data row 2\\)"):
        read_measurements(path, 6)


def test_a_quaternion_far_from_unit_norm_is_refused_with_its_row(tmp_path):
    path = tmp_path / "p.csv"
    path.write_text("q1,q2,q3,q4,q5,q6,x,y,z,qx,qy,qz,qw\n0,0,0,0,0,0,1,2,3,0,0,0,1\n"
                    "0,0,0,0,0,0,1,2,3,0,0,0,1.2\n")
    with pytest.raises(CalibrationError, match="line 3, column qw: the quaternion qx,qy,qz,qw of data row 2 "
                                               "has norm 1.2"):
        read_measurements(path, 6)


# ---- weighted least squares: a tracker's noise model ------------------------------------------

def test_tracker_whitening_is_the_inverse_square_root_of_its_covariance():
    noise = TrackerNoise(radial_mm=0.01, angular_urad=5)
    points = np.random.default_rng(0).normal(0, 2000, (20, 3))
    w, c = noise.whitening(points), noise.covariance(points)
    np.testing.assert_allclose(w @ c @ w, np.broadcast_to(np.eye(3), (20, 3, 3)), atol=1e-9)
    # the simulator's samples (built from the beam directions) have that covariance
    rng = np.random.default_rng(1)
    p = np.tile([[1500.0, -2000.0, 700.0]], (40000, 1))
    samples = noise.sample(p, rng)
    np.testing.assert_allclose(np.cov(samples.T), noise.covariance(p[:1])[0], rtol=0.05, atol=2e-6)


def test_noise_model_specifications_parse_or_are_refused_by_name():
    assert parse_noise_model("tracker:radial_mm=0.02,angular_urad=3") == TrackerNoise(0.02, 3.0)
    assert parse_noise_model("tracker") == TrackerNoise()
    for bad, message in [("camera:px=1", "unknown noise model 'camera'"),
                         ("tracker:radial=1", "'radial=1' is not radial_mm=R"),
                         ("tracker:radial_mm=x", "radial_mm must be a number"),
                         ("tracker:angular_urad=-1", "angular_urad must be a positive number")]:
        with pytest.raises(CalibrationError, match=message):
            parse_noise_model(bad)


def _tracker_experiment(em, seed, noise, n_poses=60):
    """Point data with the tracker's anisotropic, range-dependent noise (its own sampler)."""
    ex = simulate(em, n_poses=n_poses, n_heldout=150, noise_mm=0.0, seed=seed)
    rng = np.random.default_rng([seed, 9])
    noisy = ex.calibration.positions_mm + noise.sample(ex.calibration.positions_mm, rng)
    return ex, MeasurementSet(ex.calibration.q_rad, noisy)


def _tracker_ratios(em, seeds, n_poses=100):
    """Held-out RMS / Cramer-Rao RMS (the same weights), noise scales, and the unweighted
    fit's held-out RMS, per seed."""
    noise = TrackerNoise(radial_mm=0.01, angular_urad=5)
    ratios, scales, weighted, plain = [], [], [], []
    for seed in range(seeds):
        ex, data = _tracker_experiment(em, seed, noise, n_poses)
        result, _ = fit_data(em, data, PointMeasurement(noise))
        unit, _ = fit_data(em, data, PointMeasurement())
        truth = ex.heldout_true_mm
        err = np.sqrt(np.mean(np.sum((result.predict_mm(ex.heldout.q_rad) - truth) ** 2, axis=1)))
        ratios.append(err / result.predicted_rms_mm(ex.heldout.q_rad))
        scales.append(result.noise_scale)
        weighted.append(err)
        plain.append(np.sqrt(np.mean(np.sum((unit.predict_mm(ex.heldout.q_rad) - truth) ** 2, axis=1))))
    return np.array(ratios), np.array(scales), np.mean(weighted), np.mean(plain)


def test_tracker_weights_reach_the_cramer_rao_level_and_beat_unit_weights():
    """A target 80 mm off the last axis (27 parameters, no first-order rule), 12 seeds:
    held-out RMS at the Cramer-Rao level of the same weights, noise scale near 1, and no
    worse than the unweighted fit."""
    em = ErrorModel(load_ta40().with_tool("tool", pin.SE3(np.eye(3), np.array([0.08, 0.0, 0.04])), "target"))
    ratios, scales, weighted, plain = _tracker_ratios(em, 12)
    assert 0.85 < ratios.mean() < 1.15, ratios
    assert abs(scales.mean() - 1) < 0.03, scales
    assert weighted <= plain


def test_on_the_last_axis_the_tracker_sees_the_on_axis_rule_second_order_error(em):
    """The bundled tool point is on the last axis: its tilts are eliminated (rule 4), exact
    at the nominal arm only. At a tracker's 0.01 mm the true arm's tilt x ~1 mm lever shows:
    held-out RMS above 1.1x the Cramer-Rao value and the noise scale above 1 (README,
    Limitations). Off the axis (previous test) the same weights give ~1."""
    ratios, scales, _, _ = _tracker_ratios(em, 12)
    assert ratios.mean() > 1.1 and scales.mean() > 1.0, (ratios, scales)


# ---- the command line ---------------------------------------------------------------------------

def test_calibrate_reads_reflectors_from_the_header_and_reports_each_offset(em, tmp_path, capsys):
    import json

    from identification.cli import main

    ex = simulate_reflectors(em, OFFSETS_MM, 60, 1, noise=0.02, seed=3)
    write_measurements(tmp_path / "r.csv", ex.calibration)
    assert main(["calibrate", str(tmp_path / "r.csv"), "--out", str(tmp_path / "cal")]) == 0
    assert "identifiable parameters: 24 of 42" in capsys.readouterr().out
    report = json.loads((tmp_path / "cal" / "report.json").read_text())
    assert report["measurement"]["kind"] == "reflectors"
    offsets = report["instrument_estimates"]
    assert len(offsets) == 9 and all(0 < e["std"] < 0.02 and e["unit"] == "mm" for e in offsets.values())
    assert main(["report", str(tmp_path / "cal")]) == 0
    page = (tmp_path / "cal" / "report" / "report.html").read_text()
    assert "reflector3.offset_z" in page and "estimates-instrument" in page


def test_calibrate_weights_by_a_tracker_noise_model_and_states_it(em, tmp_path, capsys):
    import json

    from identification.cli import main

    noise = TrackerNoise(0.01, 5)
    _, data = _tracker_experiment(em, 1, noise)
    write_measurements(tmp_path / "p.csv", data)
    code = main(["calibrate", str(tmp_path / "p.csv"), "--out", str(tmp_path / "cal"),
                 "--noise-model", "tracker:radial_mm=0.01,angular_urad=5"])
    assert code == 0
    report = json.loads((tmp_path / "cal" / "report.json").read_text())
    assert report["measurement"]["noise"] == {"tracker_radial_mm": 0.01, "tracker_angular_urad": 5.0}
    capsys.readouterr()
    code = main(["calibrate", str(tmp_path / "p.csv"), "--out", str(tmp_path / "bad"),
                 "--noise-model", "tracker:radial=0.01"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "'radial=0.01' is not radial_mm=R" in err
    assert not (tmp_path / "bad").exists()


def test_a_pose_calibration_states_its_default_noise_weights(em, tmp_path):
    import json

    from identification.cli import main

    ex = simulate(em, n_poses=40, n_heldout=1, noise_mm=0.05, seed=2, measurement="pose")
    write_measurements(tmp_path / "pose.csv", ex.calibration)
    assert main(["calibrate", str(tmp_path / "pose.csv"), "--out", str(tmp_path / "cal")]) == 0
    noise = json.loads((tmp_path / "cal" / "report.json").read_text())["measurement"]["noise"]
    assert noise == {"position_noise_mm": 0.05, "rotation_noise_rad": np.radians(0.01)}
    assert main(["report", str(tmp_path / "cal")]) == 0
    assert "stated noise: position_noise_mm" in (tmp_path / "cal" / "report" / "report.html").read_text()


# ---- planar constraints -----------------------------------------------------------------------

def _off_axis_em():
    """A target 80 mm off the last axis: no first-order rule, so recovery is exact."""
    target = pin.SE3(np.eye(3), np.array([0.08, 0.0, 0.04]))
    return ErrorModel(load_ta40().with_tool("tool", target, "target"))


def _up_to_similarity(predicted, truth):
    """Held-out positions after the best-fit similarity: planes fix neither the frame nor the scale."""
    from identification.estimation import register_similarity

    registration, scale = register_similarity(predicted, truth)
    moved = scale * predicted @ registration.rotation.T + registration.translation_mm
    return moved - truth


def _cramer_rao_up_to_similarity(result, q):
    """The same from the plain covariance, written out: trace((I - P) J C J^T (I - P)) / N,
    P the projector on the 7 directions a similarity removes."""
    points = result.predict_mm(q)
    jac = result.error_model.jacobian(result.x, q, columns=result.identifiable.indices)
    jac = jac.reshape(-1, len(result.std))
    centred = points - points.mean(axis=0)
    basis = [np.tile(np.eye(3)[i], len(points)) for i in range(3)]
    basis += [np.cross(np.eye(3)[i], centred).ravel() for i in range(3)] + [centred.ravel()]
    projector = np.array(basis).T @ np.linalg.pinv(np.array(basis).T)
    projected = jac - projector @ jac
    return float(np.sqrt(np.trace(projected @ result.covariance @ projected.T) / len(points)))


def test_plane_jacobians_match_finite_differences():
    from identification.simulation import simulate_planes

    em = _off_axis_em()
    ex = simulate_planes(em, 3, 3, 1, noise_mm=0.0, seed=2)
    model = measurement_for(em, ex.calibration)
    rng = np.random.default_rng(0)
    x, inst = random_errors(em, rng), rng.normal(0, 0.01, 9)
    _assert_jacobians_are_central_differences(model, em, x, inst, model.register(em, ex.calibration),
                                              ex.calibration, 1e-6, [1e-6] * 9, 1e-5)


@pytest.mark.parametrize("robot_name", ["ta40", "ur5", "panda"])
@pytest.mark.parametrize("count", [3, 4])
def test_plane_rules_agree_with_the_rank_at_touches(robot_name, count):
    """Frame 0 (the instrument frame), the directions joint 1's rule moves into frame 1, and
    one length (the scale) are not identifiable: rules and rank agree, and the kept columns
    with the planes' reproduce any full error vector at touches."""
    from identification.instruments import PlanesMeasurement

    em = ErrorModel(load_robot_by_name(robot_name))
    model = PlanesMeasurement(tuple(range(count)))
    rules, numeric = analytical_elimination(em, model), numerical_elimination(em, model)
    assert rules.count == numeric.count
    scale = [e for e in rules.eliminated if "no length" in e.rule]
    assert len(scale) == 1 and all(f"frame0.{err}" not in rules.names for err in ("trans_x", "rot_x"))
    q = em.random_configurations(120, seed=2)
    jac = model.design_jacobian(em, q)[:, 0, :]
    inst = model.design_instrument_jacobian(em, q)[:, 0, :]
    kept = np.hstack([jac[:, list(rules.indices)], inst])
    full = jac @ np.random.default_rng(1).normal(size=em.n_parameters)
    fit, *_ = np.linalg.lstsq(kept, full, rcond=None)
    assert np.linalg.norm(kept @ fit - full) < 1e-7 * np.linalg.norm(full)


def test_three_planes_identify_18_ta40_parameters_and_9_plane_parameters(em):
    from identification.instruments import PlanesMeasurement

    model = PlanesMeasurement((0, 1, 2))
    assert (analytical_elimination(em, model).count, len(model.instrument_layout)) == (18, 9)


def test_planes_noise_free_recover_the_arm_up_to_a_similarity():
    from identification.simulation import simulate_planes

    em = _off_axis_em()
    ex = simulate_planes(em, 3, 40, 100, noise_mm=0.0, seed=1)
    result, _ = fit_data(em, ex.calibration)
    assert result.converged and result.identifiable.count == 20 and np.abs(result.residuals).max() < 1e-9
    assert np.abs(_up_to_similarity(result.predict_mm(ex.heldout.q_rad), ex.heldout_true)).max() < 1e-6


def test_planes_with_noise_reach_the_cramer_rao_level():
    from identification.simulation import simulate_planes

    em = _off_axis_em()
    ratios, sigmas = [], []
    for seed in range(8):
        ex = simulate_planes(em, 3, 40, 150, noise_mm=0.01, seed=seed)
        result, _ = fit_data(em, ex.calibration)
        error = _up_to_similarity(result.predict_mm(ex.heldout.q_rad), ex.heldout_true)
        predicted = result.predicted_rms_mm(ex.heldout.q_rad, up_to_similarity=True)
        assert predicted == pytest.approx(_cramer_rao_up_to_similarity(result, ex.heldout.q_rad), rel=1e-6)
        ratios.append(np.sqrt(np.mean(np.sum(error**2, axis=1))) / predicted)
        sigmas.append(result.sigma_mm)
    assert 0.8 < np.mean(ratios) < 1.2, ratios
    assert abs(np.mean(sigmas) / 0.01 - 1) < 0.1, sigmas


def test_a_planes_file_needs_three_non_parallel_planes(em, tmp_path):
    from identification.workflow import calibrate_measurements

    q = em.random_configurations(12, seed=0)
    rows = "".join(",".join(map(str, row)) + f",{i % 2}\n" for i, row in enumerate(q))
    text = "q1,q2,q3,q4,q5,q6,plane\n" + rows
    (tmp_path / "two.csv").write_text(text)
    data = read_measurements(tmp_path / "two.csv", 6)
    with pytest.raises(CalibrationError, match=r"touches of 2 plane\(s\).*three or more non-parallel"):
        calibrate_measurements(em.robot, data, model="geometric")
    (tmp_path / "bad.csv").write_text("q1,q2,q3,q4,q5,q6,plane\n0,0,0,0,0,0,1.5\n")
    with pytest.raises(CalibrationError, match="line 2, column plane: the plane id of data row 1 is 1.5"):
        read_measurements(tmp_path / "bad.csv", 6)


def test_calibrate_reads_plane_touches_from_the_header(em, tmp_path, capsys):
    import json

    from identification.cli import main
    from identification.simulation import simulate_planes

    ex = simulate_planes(em, 3, 30, 1, noise_mm=0.01, seed=3)
    write_measurements(tmp_path / "planes.csv", ex.calibration)
    assert (tmp_path / "planes.csv").read_text().splitlines()[0] == "q1,q2,q3,q4,q5,q6,plane"
    assert main(["calibrate", str(tmp_path / "planes.csv"), "--out", str(tmp_path / "cal")]) == 0
    assert "identifiable parameters: 18 of 42" in capsys.readouterr().out
    report = json.loads((tmp_path / "cal" / "report.json").read_text())
    assert report["measurement"]["kind"] == "planes" and len(report["instrument_estimates"]) == 9


# ---- a calibrated camera ----------------------------------------------------------------------

CAMERA_INFO = """image_width: 1280
image_height: 960
camera_name: cell
camera_matrix:
  rows: 3
  cols: 3
  data: [1200, 0, 640, 0, 1210, 480, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.05, -0.02, 0.001, -0.001, 0.003]
"""
TARGETS_MM = [[80.0, 0.0, 40.0], [-40.0, 70.0, 40.0]]


@pytest.fixture(scope="module")
def intrinsics(tmp_path_factory):
    from identification.instruments import read_camera_info

    path = tmp_path_factory.mktemp("camera") / "camera.yaml"
    path.write_text(CAMERA_INFO)
    return read_camera_info(path)


def test_camera_info_is_read_and_bad_files_are_named(intrinsics, tmp_path):
    from identification.instruments import read_camera_info

    assert intrinsics.matrix[1, 1] == 1210 and (intrinsics.width, intrinsics.height) == (1280, 960)
    np.testing.assert_array_equal(intrinsics.distortion, [0.05, -0.02, 0.001, -0.001, 0.003])
    for text, message in [("image_width: 10\n", "key 'K' is missing"),
                          (CAMERA_INFO.replace("plumb_bob", "equidistant"), "only plumb_bob"),
                          (CAMERA_INFO.replace("[1200, 0, 640,", "[1200, 0,"), "must hold 9 numbers"),
                          ("[1, 2", "not valid YAML")]:
        (tmp_path / "c.yaml").write_text(text)
        with pytest.raises(CalibrationError, match=f"c.yaml: .*{message}"):
            read_camera_info(tmp_path / "c.yaml")


def test_the_projection_is_the_plumb_bob_model(intrinsics):
    """cv2.projectPoints against the plumb_bob formulas written out, and its Jacobian in the
    point against central differences."""
    from identification.instruments.camera import project

    points = np.random.default_rng(0).uniform([-800, -600, 2000], [800, 600, 5000], (20, 3))
    pixels, jac = project(points, intrinsics)
    k1, k2, p1, p2, k3 = intrinsics.distortion
    x, y = points[:, 0] / points[:, 2], points[:, 1] / points[:, 2]
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    k = intrinsics.matrix
    np.testing.assert_allclose(pixels, np.column_stack([k[0, 0] * xd + k[0, 2], k[1, 1] * yd + k[1, 2]]),
                               atol=1e-9)
    for j in range(3):
        d = np.zeros(3)
        d[j] = 1e-3
        fd = (project(points + d, intrinsics)[0] - project(points - d, intrinsics)[0]) / 2e-3
        np.testing.assert_allclose(jac[:, :, j], fd, atol=1e-6)


def test_camera_jacobians_match_finite_differences(em, intrinsics):
    from identification.instruments import CameraMeasurement
    from identification.simulation import simulate_camera

    ex = simulate_camera(em, TARGETS_MM, intrinsics, 5, 1, pixel_noise_px=0.5, seed=2)
    model = CameraMeasurement(intrinsics, 2)
    rng = np.random.default_rng(4)
    x, offsets = random_errors(em, rng), np.asarray(TARGETS_MM).ravel() + rng.normal(0, 3, 6)
    _assert_jacobians_are_central_differences(model, em, x, offsets, ex.instrument, ex.calibration,
                                              1e-5, [1e-4] * 6, 1e-6)


@pytest.mark.parametrize("robot_name", ["ta40", "ur5", "panda"])
def test_camera_rules_agree_with_the_rank(robot_name):
    """Frame n into the target offsets, and one length (a ray has none): TA-40 23 + 3k."""
    from identification.instruments import CameraMeasurement

    em = ErrorModel(load_robot_by_name(robot_name))
    for count in (1, 2):
        model = CameraMeasurement(count=count)
        rules, numeric = analytical_elimination(em, model), numerical_elimination(em, model)
        assert rules.count == numeric.count
        assert len([e for e in rules.eliminated if "no length" in e.rule]) == 1
    if robot_name == "ta40":
        assert rules.count == 23


def test_a_camera_recovers_the_arm_noise_free_and_reaches_the_cramer_rao_level(em, intrinsics):
    """Noise-free: held-out pixels to 1e-6 px. With 0.5 px noise, 8 seeds: held-out pixel
    RMS against the Cramer-Rao prediction of the same fit (camera pose and targets included)."""
    from identification.instruments import CameraMeasurement
    from identification.simulation import simulate_camera

    model = CameraMeasurement(intrinsics, 2, pixel_noise_px=0.5)
    ex = simulate_camera(em, TARGETS_MM, intrinsics, 80, 50, pixel_noise_px=0.0, seed=1)
    result, _ = fit_data(em, ex.calibration, model)
    assert result.converged and result.identifiable.count == 23
    assert np.nanmax(np.abs(result.predict_observations(ex.heldout) - ex.heldout_true)) < 1e-6
    ratios, scales = [], []
    for seed in range(8):
        ex = simulate_camera(em, TARGETS_MM, intrinsics, 80, 150, pixel_noise_px=0.5, seed=seed)
        result, _ = fit_data(em, ex.calibration, model)
        d = (result.predict_observations(ex.heldout) - ex.heldout_true).reshape(150, -1, 2)
        achieved = np.sqrt(np.nanmean(np.sum(d**2, axis=2)))
        ratios.append(achieved / result.predicted_observation_rms(ex.heldout))
        scales.append(result.noise_scale)
    assert 0.85 < np.mean(ratios) < 1.15, ratios
    assert abs(np.mean(scales) - 1) < 0.05


def test_calibrate_takes_pixels_with_a_camera_file(em, intrinsics, tmp_path, capsys):
    import json

    from identification.cli import main
    from identification.simulation import simulate_camera

    ex = simulate_camera(em, TARGETS_MM, intrinsics, 60, 1, pixel_noise_px=0.5, seed=3)
    write_measurements(tmp_path / "px.csv", ex.calibration)
    (tmp_path / "camera.yaml").write_text(CAMERA_INFO)
    assert main(["calibrate", str(tmp_path / "px.csv"), "--out", str(tmp_path / "none")]) == 2
    assert "pass --camera camera_info.yaml" in capsys.readouterr().err
    assert main(["calibrate", str(tmp_path / "px.csv"), "--camera", str(tmp_path / "camera.yaml"),
                 "--out", str(tmp_path / "cal")]) == 0
    assert "identifiable parameters: 23 of 42" in capsys.readouterr().out
    report = json.loads((tmp_path / "cal" / "report.json").read_text())
    assert report["measurement"] == {"kind": "camera", "noise": {"pixel_noise_px": 0.5}, "reference": {}}
    assert len(report["instrument_estimates"]) == 6


def test_calibrate_takes_two_cameras_with_camera_2_columns_and_refuses_a_mismatch(em, intrinsics, tmp_path,
                                                                                   capsys):
    """Header u1,v1,u2,v2,u1_cam2,...: round trip, ``--camera`` twice, camera 2's pose reported;
    one --camera for a two-camera file is refused with the file named."""
    import json

    from identification.cli import main
    from identification.simulation import simulate_camera

    ex = simulate_camera(em, TARGETS_MM, intrinsics, 60, 1, pixel_noise_px=0.5, seed=3,
                         second_azimuth_deg=80.0)
    write_measurements(tmp_path / "px.csv", ex.calibration)
    header = (tmp_path / "px.csv").read_text().splitlines()[0]
    assert header.endswith(",u1,v1,u2,v2,u1_cam2,v1_cam2,u2_cam2,v2_cam2")
    back = read_measurements(tmp_path / "px.csv")
    assert back.cameras == 2 and back.kind == "camera"
    np.testing.assert_array_equal(np.isnan(back.readings), np.isnan(ex.calibration.readings))
    (tmp_path / "camera.yaml").write_text(CAMERA_INFO)
    camera = str(tmp_path / "camera.yaml")
    assert main(["calibrate", str(tmp_path / "px.csv"), "--camera", camera,
                 "--out", str(tmp_path / "no")]) == 2
    err = capsys.readouterr().err
    assert "px.csv" in err and "2 camera(s) but 1 camera_info" in err
    assert not (tmp_path / "no").exists()
    assert main(["calibrate", str(tmp_path / "px.csv"), "--camera", camera, "--camera", camera,
                 "--out", str(tmp_path / "cal")]) == 0
    assert "identifiable parameters: 23 of 42" in capsys.readouterr().out
    report = json.loads((tmp_path / "cal" / "report.json").read_text())
    estimates = report["instrument_estimates"]
    assert len(estimates) == 12
    rotation = [estimates[f"camera2.rot_{a}"] for a in "xyz"]
    values = [r["value"] if isinstance(r, dict) else r[0] for r in rotation]
    np.testing.assert_allclose(values, ex.true_instrument[-3:], atol=2e-3)


# ---- circle point analysis ------------------------------------------------------------------------

def _circle_poses(em, seed=3):
    """One joint at a time through +-1 rad (within its limits) from one configuration."""
    from identification.simulation import circle_configurations

    return circle_configurations(em, em.random_configurations(1, seed)[0])


def test_forbes_plane_and_circle_fits_recover_a_known_circle():
    from identification.axes import fit_circle, fit_plane

    rng = np.random.default_rng(0)
    t = rng.uniform(0, 2, 30)
    circle = np.column_stack([3 + 250 * np.cos(t), -7 + 250 * np.sin(t)])
    centre, radius, rms = fit_circle(circle + rng.normal(0, 0.01, circle.shape))
    np.testing.assert_allclose(centre, [3, -7], atol=0.02)
    assert abs(radius - 250) < 0.02 and 0.005 < rms < 0.015
    points = np.column_stack([circle, np.zeros(30)]) @ pin.exp3(np.array([0.3, -0.2, 0.1])).T
    _, normal, plane_rms = fit_plane(points)
    assert abs(abs(normal @ pin.exp3(np.array([0.3, -0.2, 0.1]))[:, 2]) - 1) < 1e-12 and plane_rms < 1e-9


def test_circle_axes_are_the_true_arms_axes_from_noise_free_points():
    """Every joint's circle axis on the true arm's axis (0 angle, 0 distance), the direction
    right-handed with the joint's motion: an estimate that uses no model."""
    from identification.axes import compare_axes, joint_circles
    from identification.estimation import CalibrationResult
    from identification.simulation import random_instrument

    em = _off_axis_em()
    rng = np.random.default_rng(0)
    x, instrument = random_errors(em, rng), random_instrument(rng)
    q = _circle_poses(em)
    circles = joint_circles(MeasurementSet(q, instrument.apply(em.positions_mm(x, q))))
    assert [c.joint for c in circles] == list(range(em.n_joints))
    truth = CalibrationResult(em, instrument, analytical_elimination(em), x, np.zeros(0), np.zeros((0, 0)),
                              np.zeros((0, 3)), np.nan, np.zeros(0), np.nan, 0, True, "")
    for c in compare_axes(circles, truth):
        assert c.angle_rad < 1e-9 and c.distance_mm < 1e-7, c


def test_a_circle_counts_the_shared_reference_pose_once():
    """simulate --circle-points 9: each joint's sweep passes through the same reference pose,
    which is in every circle's rows (9 + 5 for six joints) but is one of its 9 points (issue 20)."""
    from identification.axes import joint_circles
    from identification.simulation import circle_configurations

    em = _off_axis_em()
    q = circle_configurations(em, np.zeros(em.n_joints), 9)
    circles = joint_circles(MeasurementSet(q, em.positions_mm(np.zeros(em.n_parameters), q)))
    assert [len(c.rows) for c in circles] == [9 + em.n_joints - 1] * em.n_joints
    assert [c.n_points for c in circles] == [9] * em.n_joints


def test_axes_command_compares_the_circles_with_a_calibration(tmp_path, capsys):
    """Circles measured on the arm a calibration identified: its axes are closer to them
    than the nominal model's are."""
    import json

    from identification.cli import main

    em = ErrorModel(load_ta40())
    ex = simulate(em, n_poses=100, n_heldout=1, noise_mm=0.01, seed=6)
    write_measurements(tmp_path / "calib.csv", ex.calibration)
    assert main(["calibrate", str(tmp_path / "calib.csv"), "--out", str(tmp_path / "cal")]) == 0
    q = _circle_poses(em, seed=2)
    rng = np.random.default_rng(1)
    points = ex.instrument.apply(em.positions_mm(ex.true_x, q)) + rng.normal(0, 0.01, (len(q), 3))
    write_measurements(tmp_path / "circles.csv", MeasurementSet(q, points))
    capsys.readouterr()
    assert main(["axes", str(tmp_path / "circles.csv"), str(tmp_path / "cal"), "--json"]) == 0
    calibrated = json.loads(capsys.readouterr().out)["axes"]
    assert main(["axes", str(tmp_path / "circles.csv"), "--json"]) == 0
    nominal = json.loads(capsys.readouterr().out)["axes"]
    # q6: the tool point is within a millimetre of its axis, too small a circle for an axis
    assert [a["q_column"] for a in calibrated] == ["q1", "q2", "q3", "q4", "q5"]
    assert np.mean([a["distance_to_model_mm"] for a in calibrated]) < np.mean(
        [a["distance_to_model_mm"] for a in nominal])
    assert max(a["angle_to_model_mrad"] for a in calibrated) < 0.5
    assert main(["axes", str(tmp_path / "calib.csv")]) == 2
    assert "no circle" in capsys.readouterr().err


# ---- two cameras ------------------------------------------------------------------------------


def test_two_camera_jacobians_match_finite_differences(em, intrinsics):
    """Arm, target offsets and camera 2's pose (t_21 mm, rotation vector rad) by central differences."""
    from identification.instruments import CameraMeasurement
    from identification.simulation import simulate_camera

    ex = simulate_camera(em, TARGETS_MM, intrinsics, 5, 1, pixel_noise_px=0.5, seed=2,
                         second_azimuth_deg=80.0)
    model = CameraMeasurement(intrinsics, 2, second=intrinsics)
    rng = np.random.default_rng(4)
    x = random_errors(em, rng)
    instrument = np.asarray(ex.true_instrument) + np.r_[rng.normal(0, 3, 9), rng.normal(0, 0.01, 3)]
    steps = [1e-4] * 9 + [1e-7] * 3
    lin = _assert_jacobians_are_central_differences(model, em, x, instrument, ex.instrument, ex.calibration,
                                                    1e-5, steps, 1e-5, instrument_relative=True)
    assert lin.residual.shape == (5, 8) and lin.instrument_jacobian.shape == (5, 8, 12)
    assert np.abs(lin.instrument_jacobian[:, 4:, 9:]).max() > 1.0  # camera 2's rows depend on its pose
    assert np.abs(lin.instrument_jacobian[:, :4, 6:]).max() == 0.0  # camera 1's do not


@pytest.mark.parametrize("robot_name", ["ta40", "ur5", "panda"])
def test_two_camera_rules_agree_with_the_rank(robot_name):
    """Camera 2's pose adds 6 full-rank instrument columns: the rules stay those of one camera."""
    from identification.instruments import CameraIntrinsics, CameraMeasurement

    em = ErrorModel(load_robot_by_name(robot_name))
    for count in (1, 2):
        model = CameraMeasurement(count=count, second=CameraIntrinsics.ideal())
        rules, numeric = analytical_elimination(em, model), numerical_elimination(em, model)
        assert rules.count == numeric.count
        assert rules.count == analytical_elimination(em, CameraMeasurement(count=count)).count
    if robot_name == "ta40":
        assert rules.count == 23


def _depth_std_mm(result, data):
    """Cramer-Rao std (mm) of the targets' depth (camera 1's optical z), RMS over ``data``'s poses."""
    model = result.measurement
    k3 = 3 * model.count
    _, arm, inst = model._targets._jacobians(result.error_model, result.x, result.instrument[:k3], data.q_rad,
                                             result.registration.rotation, result.identifiable.indices)
    jac = np.concatenate([arm, inst, np.zeros((len(data), k3, len(result.instrument) - k3))], axis=2)[:, 2::3]
    return float(np.sqrt(np.einsum("nip,pq,niq->ni", jac, result.joint_covariance, jac).mean()))


def test_two_cameras_recover_the_arm_and_camera_2_and_see_depth_better_than_one(em, intrinsics):
    """Noise-free: held-out pixels to 1e-6 px and camera 2's pose to 1e-6. With 0.5 px, 6 seeds:
    held-out pixel RMS at the Cramer-Rao level; the predicted depth std of the targets (camera 1's
    optical z) with two cameras 80 degrees apart is below 0.85 of that with camera 1 alone on the
    same poses (measured 0.73-0.78: about the 1/sqrt(2) of twice the pixels, not a triangulation,
    since camera 2's baseline is estimated with the arm; the one length kept at nominal is the
    only scale either has)."""
    from identification.instruments import CameraMeasurement
    from identification.simulation import simulate_camera

    model = CameraMeasurement(intrinsics, 2, pixel_noise_px=0.5, second=intrinsics)
    ex = simulate_camera(em, TARGETS_MM, intrinsics, 80, 50, pixel_noise_px=0.0, seed=1,
                         second_azimuth_deg=80.0)
    result, _ = fit_data(em, ex.calibration, model)
    assert result.converged and result.identifiable.count == 23
    assert np.nanmax(np.abs(result.predict_observations(ex.heldout) - ex.heldout_true)) < 1e-6
    # camera 2's pose is free of the kept scale only up to it: compare its rotation exactly
    np.testing.assert_allclose(result.instrument[-3:], ex.true_instrument[-3:], atol=1e-6)
    ratios, scales, depth = [], [], []
    for seed in range(6):
        ex = simulate_camera(em, TARGETS_MM, intrinsics, 80, 150, pixel_noise_px=0.5, seed=seed,
                             second_azimuth_deg=80.0)
        result, _ = fit_data(em, ex.calibration, model)
        d = (result.predict_observations(ex.heldout) - ex.heldout_true).reshape(150, -1, 2)
        achieved = np.sqrt(np.nanmean(np.sum(d**2, axis=2)))
        ratios.append(achieved / result.predicted_observation_rms(ex.heldout))
        scales.append(result.noise_scale)
        one_camera = MeasurementSet(ex.calibration.q_rad, ex.calibration.readings[:, :4], "<camera 1 alone>",
                                    kind="camera")
        one, _ = fit_data(em, one_camera, CameraMeasurement(intrinsics, 2, pixel_noise_px=0.5))
        depth.append(_depth_std_mm(result, ex.heldout) / _depth_std_mm(one, ex.heldout))
    assert 0.85 < np.mean(ratios) < 1.15, ratios
    assert abs(np.mean(scales) - 1) < 0.05
    assert max(depth) < 0.85, depth
