"""ISO 9283 AP and RP: the standard's formulas on hand-computed cases, the test points, before/after."""

from __future__ import annotations

import numpy as np
import pytest

from identification.iso9283 import Cube, cube_test_points, measured_iso9283, pose_characteristics


def test_ap_and_rp_equal_the_hand_computed_values():
    # two cycles at (1,0,0) and (3,0,0) for a command at the origin: mean (2,0,0), AP = 2;
    # l = (1, 1): l_bar = 1, S_l = 0, RP = 1
    two = pose_characteristics(np.array([[1.0, 0, 0], [3.0, 0, 0]]), np.zeros(3))
    assert (two.ap_mm, two.rp_mm) == (pytest.approx(2.0), pytest.approx(1.0))
    # three cycles (0,0,0), (0,3,0), (0,0,6): mean (0,1,2), AP = sqrt(5) from the origin;
    # l = sqrt(5), sqrt(8), sqrt(17): l_bar = 3.0625336, S_l = 0.9650554 (n - 1 = 2), RP = 5.9576998
    three = pose_characteristics(np.array([[0.0, 0, 0], [0, 3, 0], [0, 0, 6]]), np.zeros(3))
    assert three.ap_mm == pytest.approx(2.2360680, abs=1e-7)
    assert three.rp_mm == pytest.approx(5.9576998, abs=1e-6)


def test_p1_is_the_cube_centre_and_p2_to_p5_are_a_tenth_of_the_diagonal_from_the_plane_corners():
    points = cube_test_points(Cube(np.array([100.0, 0.0, 50.0]), 200.0))
    np.testing.assert_allclose(points[0], [100.0, 0.0, 50.0])
    diagonal = np.linalg.norm([200.0 * np.sqrt(2), 200.0])  # of the plane C1 C2 C7 C8
    corners = np.array([[0, -100, -50], [200, 100, -50], [200, 100, 150], [0, -100, 150]], float)
    for p, c in zip(points[1:], corners):
        assert np.linalg.norm(p - c) == pytest.approx(0.1 * diagonal)
        assert np.linalg.norm(p - points[0]) == pytest.approx(0.4 * diagonal)
    # all on the diagonal plane x - 100 = y
    np.testing.assert_allclose(points[:, 0] - 100.0, points[:, 1], atol=1e-12)


def test_repeated_measurements_are_grouped_by_pose_and_judged_against_each_model():
    def offset_model(shift):
        return lambda q: (np.array([q[0], q[1], 0.0]) + shift, np.zeros((3, 2)))

    q = np.array([[0.0, 0.0]] * 3 + [[1.0, 2.0]] * 3)
    measured = np.array([[0.5, 0, 0], [0.5, 0.1, 0], [0.5, -0.1, 0],
                         [1.5, 2, 0], [1.5, 2.1, 0], [1.5, 1.9, 0]])
    poses = measured_iso9283(offset_model(np.array([0.5, 0, 0])), offset_model(np.zeros(3)), q, measured,
                             np.array([1, 2, 3, 1, 2, 3]))
    assert len(poses) == 2
    for pose in poses:
        assert pose.before.ap_mm == pytest.approx(0.5) and pose.after.ap_mm == pytest.approx(0.0, abs=1e-12)
        assert pose.before.rp_mm == pose.after.rp_mm


# ---- the command line: --truth of a simulated arm with joint terms, --measurements checked ----

@pytest.fixture(scope="module")
def harmonic(tmp_path_factory):
    """A TA-40 whose joints carry 1 mrad transmission harmonics (simulate), calibrated with the
    geometric model and with the full one (model.json holds the harmonics)."""
    from identification.cli import main

    root = tmp_path_factory.mktemp("harmonic")
    assert main(["simulate", "--poses", "80", "--heldout", "5", "--harmonic-mrad", "1", "--seed", "3",
                 "--out", str(root / "sim")]) == 0
    for model in ("geometric", "full"):
        assert main(["calibrate", str(root / "sim" / "calibration.csv"), "--model", model,
                     "--out", str(root / model)]) == 0
    return root


def _iso(capsys, *argv):
    from identification.cli import main

    capsys.readouterr()
    code = main(["iso9283", *map(str, argv)])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_the_truth_of_a_simulated_arm_holds_its_harmonics_and_reproduces_its_measurements(harmonic):
    """truth.json's true arm, joint terms included, puts the tool where simulate measured it
    (to the 0.05 mm noise); without its harmonics it misses by the harmonics' millimetre."""
    import dataclasses

    from identification.data import read_measurements
    from identification.iso9283 import read_truth
    from identification.kinematic_errors import ErrorModel
    from identification.record import CalibrationRecord

    record = CalibrationRecord.read(harmonic / "full")
    truth = read_truth(str(harmonic / "sim" / "truth.json"), record)
    assert truth.harmonics_rad is not None and np.abs(truth.harmonics_rad).max() > 1e-4
    measured = read_measurements(harmonic / "sim" / "calibration.csv", 6)
    em = ErrorModel(record.nominal_robot())
    miss = np.linalg.norm(truth.positions_mm(em, measured.q_rad) - measured.positions_mm, axis=1)
    rigid = dataclasses.replace(truth, harmonics_rad=None)
    rigid_miss = np.linalg.norm(rigid.positions_mm(em, measured.q_rad) - measured.positions_mm, axis=1)
    assert np.sqrt(np.mean(miss**2)) < 0.15 < 0.4 < np.sqrt(np.mean(rigid_miss**2))


def test_truth_json_names_its_urdf_relative_to_itself(harmonic, tmp_path, monkeypatch):
    """No absolute path of the machine it was written on (issue 20): the URDF relative to
    truth.json's directory, read back from there whatever the current directory."""
    import json
    from pathlib import Path

    from identification.iso9283 import read_truth
    from identification.record import CalibrationRecord
    from ta40_pin.urdf_gen import TA40_URDF_PATH

    stored = json.loads((harmonic / "sim" / "truth.json").read_text())["robot"]["urdf"]
    assert not Path(stored).is_absolute()
    assert (harmonic / "sim" / stored).resolve() == Path(TA40_URDF_PATH).resolve()
    monkeypatch.chdir(tmp_path)
    record = CalibrationRecord.read(harmonic / "full")
    assert read_truth(str(harmonic / "sim" / "truth.json"), record).true_x.size == 42


def test_iso9283_truth_judges_the_complete_model_after_calibration(harmonic, capsys):
    """After: the compensated commands of model.json (harmonics included) on the true arm reach
    P1..P5 near the noise; a geometric calibration's commands miss by the harmonics."""
    ap_after = {}
    for model in ("geometric", "full"):
        code, out, err = _iso(capsys, harmonic / model, "--truth", harmonic / "sim" / "truth.json",
                              "--cycles", 3)
        assert code == 0, err
        ap_after[model] = max(float(line.split()[2]) for line in out.splitlines() if line.startswith("P"))
    assert ap_after["full"] < 0.15 < 0.3 < ap_after["geometric"], ap_after


_POSES = np.array([[0.6, -0.3, 0.4, 0.2, 0.5, -0.1],  # not in sorted order: q1 falls then rises
                   [-0.6, 0.2, -0.3, -0.4, 0.6, 0.3],
                   [0.1, -0.5, 0.6, 0.5, -0.4, 0.2]])


def _measurements(harmonic, path, cycles=(1, 2, 3), scale=1.0, edit=None, poses=_POSES):
    """Repeated measurements of the true arm at ``poses``, file order pose by pose; ``edit``
    changes the rows after the fact."""
    from identification.iso9283 import read_truth
    from identification.kinematic_errors import ErrorModel
    from identification.record import CalibrationRecord

    record = CalibrationRecord.read(harmonic / "full")
    truth = read_truth(str(harmonic / "sim" / "truth.json"), record)
    attained = truth.positions_mm(ErrorModel(record.nominal_robot()), poses)
    rng = np.random.default_rng(5)
    rows = [[*q, *(scale * (p + rng.normal(0, 0.01, 3))), c]
            for q, p in zip(poses, attained) for c in cycles]
    if edit is not None:
        edit(rows)
    header = ",".join([f"q{j + 1}" for j in range(6)] + ["x", "y", "z", "cycle"])
    path.write_text("# repeated measurements\n" + header + "\n"
                    + "".join(",".join(repr(float(v)) for v in row) + "\n" for row in rows))
    return path


def test_measured_poses_are_numbered_in_file_order_and_printed_with_their_joints(harmonic, tmp_path, capsys):
    path = _measurements(harmonic, tmp_path / "m.csv")
    code, out, err = _iso(capsys, harmonic / "full", "--measurements", path)
    assert code == 0, err
    lines = [line for line in out.splitlines() if line.startswith("pose ") and line.split()[1].isdigit()]
    assert [line.split()[1] for line in lines] == ["1", "2", "3"]
    for line, q in zip(lines, _POSES):
        np.testing.assert_allclose([float(v) for v in line.split()[-1].split(",")], q, atol=1e-6)
        assert float(line.split()[3]) < 0.15  # AP after: the complete model at the noise level


def _refused(capsys, harmonic, path, *words):
    code, out, err = _iso(capsys, harmonic / "full", "--measurements", path)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert not out and all(word in err for word in words), err


def test_measurements_in_metres_are_refused_in_one_line(harmonic, tmp_path, capsys):
    _refused(capsys, harmonic, _measurements(harmonic, tmp_path / "m.csv", scale=1e-3), "metres",
             "--length-unit m")


def test_a_joint_absurdly_beyond_its_limits_is_refused_naming_line_and_column(harmonic, tmp_path, capsys):
    def nine(rows):
        rows[4][1] = 9.0  # data row 5, q2

    _refused(capsys, harmonic, _measurements(harmonic, tmp_path / "m.csv", edit=nine), "line 7", "column q2",
             "beyond the joint's limits")


def test_a_cycle_that_is_not_a_whole_number_is_refused(harmonic, tmp_path, capsys):
    path = _measurements(harmonic, tmp_path / "m.csv", cycles=(1, 1.5, 3))
    _refused(capsys, harmonic, path, "line 4", "column cycle", "not a whole number")


def test_a_pose_measured_twice_in_one_cycle_is_refused_naming_both_lines(harmonic, tmp_path, capsys):
    path = _measurements(harmonic, tmp_path / "m.csv", cycles=(1, 2, 2))
    _refused(capsys, harmonic, path, "line 5", "first at line 4", "column cycle")


def test_a_joint_just_beyond_its_limit_warns_and_strict_refuses(harmonic, tmp_path, capsys):
    from identification.kinematic_errors import ErrorModel
    from identification.workflow import load_robot

    poses = _POSES.copy()
    poses[0, 1] = ErrorModel(load_robot()).upper_rad[1] + 0.01  # pose 1, every cycle
    path = _measurements(harmonic, tmp_path / "m.csv", poses=poses)
    code, out, err = _iso(capsys, harmonic / "full", "--measurements", path)
    assert code == 0 and "outside the robot's limits" in err and "column q2" in err, err
    code, out, err = _iso(capsys, harmonic / "full", "--measurements", path, "--strict")
    assert code == 2 and len(err.strip().splitlines()) == 1 and "drop --strict" in err and not out, err


def test_a_truth_outside_the_fitted_families_is_read_back_whole(tmp_path):
    """A twin with a non-linear sag and third harmonics (simulate's sag= and harmonic_orders=):
    truth.json keeps both, and the truth read back reproduces the noise-free held-out points
    to round-off; read as a lumped sag with first and second harmonics it would miss."""
    import dataclasses

    from identification.iso9283 import Truth
    from identification.kinematic_errors import ErrorModel
    from identification.simulation import read_truth, simulate
    from identification.workflow import load_robot

    robot = load_robot()
    em = ErrorModel(robot)
    experiment = simulate(em, 20, 30, seed=4, deflection_mm=1.0, harmonic_mrad=1.0, sag="nonlinear",
                          harmonic_orders=(3,))
    experiment.write(tmp_path / "sim", robot)
    file = read_truth(str(tmp_path / "sim" / "truth.json"))
    assert (file.sag, file.harmonic_orders) == ("nonlinear", (3,))
    truth = Truth(file.errors_of(em.names), file.instrument, file.compliance_rad_per_nm, file.harmonics_rad,
                  file.sag, file.harmonic_orders)
    q = experiment.heldout.q_rad
    np.testing.assert_allclose(truth.positions_mm(em, q), experiment.heldout_true_mm, atol=1e-9)
    lumped = dataclasses.replace(truth, sag="lumped", harmonic_orders=(1,))
    assert np.abs(lumped.positions_mm(em, q) - experiment.heldout_true_mm).max() > 0.05
