"""The calibrated range a calibration keeps (model.json version 4) and what its consumers do with
it: accuracy predicts over it, predict and compensate count the poses beyond it on a joint with
a joint term, and refuse them with --strict."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from identification.calibrated_model import CalibratedModel
from identification.cli import main
from identification.data import write_measurements
from identification.kinematic_errors import ErrorModel
from identification.simulation import simulate
from identification.workflow import load_robot

from .test_validate_instruments import _refused

NARROW_JOINT = 1
"""Joint 2 (0-based 1) is measured over 1 rad only."""


@pytest.fixture(scope="module")
def harmonic(tmp_path_factory):
    """(calibration directory, held-out joints (N, 6) rad) of a harmonic TA-40 twin whose joint 2
    covers 1 rad, calibrated with --model harmonic."""
    out = tmp_path_factory.mktemp("harmonic")
    ex = simulate(ErrorModel(load_robot()), 150, 50, seed=4, harmonic_mrad=0.2,
                  frozen_joints={NARROW_JOINT: 1.0})
    write_measurements(out / "cal.csv", ex.calibration)
    assert main(["calibrate", str(out / "cal.csv"), "--out", str(out / "cal"), "--model", "harmonic"]) == 0
    return out / "cal", ex.heldout.q_rad


def _kept_joints(directory) -> np.ndarray:
    """The joints of poses.csv's rows not flagged as outliers, read as plain CSV."""
    with (directory / "poses.csv").open() as f:
        rows = [r for r in csv.DictReader(line for line in f if not line.startswith("#"))
                if r["outlier"] == "0"]
    return np.array([[float(r[f"q{j}_rad"]) for j in range(1, 7)] for r in rows])


def _joints_file(path, q_rad):
    rows = "".join(",".join(repr(float(v)) for v in row) + "\n" for row in q_rad)
    path.write_text("q1,q2,q3,q4,q5,q6\n" + rows)
    return path


def _beyond(harmonic_dir, n_poses, n_out):
    """``n_poses`` poses of the fit (inside the range), the first ``n_out`` of them with joint 2
    0.3 rad beyond its calibrated range (within the URDF limits)."""
    model = CalibratedModel.load(harmonic_dir)
    j, em = NARROW_JOINT, model.error_model
    calibrated = model.calibrated_range
    q = _kept_joints(harmonic_dir)[:n_poses]
    above, below = em.upper_rad[j] - calibrated.upper[j], calibrated.lower[j] - em.lower_rad[j]
    assert max(above, below) > 0.6  # room within the URDF limits
    q[:n_out, j] = calibrated.upper[j] + 0.3 if above > below else calibrated.lower[j] - 0.3
    return q


def test_model_json_keeps_each_joints_range_over_the_rows_the_fit_kept(harmonic):
    directory, _ = harmonic
    content = json.loads((directory / "model.json").read_text())
    assert content["schema_version"] == 4
    kept = _kept_joints(directory)
    np.testing.assert_allclose(content["calibrated_range"]["lower"], kept.min(axis=0), rtol=0, atol=1e-9)
    np.testing.assert_allclose(content["calibrated_range"]["upper"], kept.max(axis=0), rtol=0, atol=1e-9)
    spread = np.subtract(content["calibrated_range"]["upper"], content["calibrated_range"]["lower"])
    assert spread[NARROW_JOINT] < 1.0 < spread.min(initial=9, where=np.arange(6) != NARROW_JOINT)


def test_a_points_position_scatter_is_its_sigma(harmonic):
    content = json.loads((harmonic[0] / "model.json").read_text())
    assert content["scatter_mm"] == pytest.approx(content["sigma"], rel=1e-9)


def test_predict_counts_the_poses_beyond_the_calibrated_range_and_strict_refuses_them(harmonic, tmp_path,
                                                                                      capsys):
    directory, q_heldout = harmonic
    joints = _joints_file(tmp_path / "q.csv", _beyond(directory, 50, 3))
    capsys.readouterr()
    assert main(["predict", str(directory), str(joints), "--out", str(tmp_path / "p.csv"), "--json"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["beyond_calibrated_range"] == 3
    assert "3 of 50 poses beyond the calibrated range" in err and "q2" in err
    strict = tmp_path / "strict.csv"
    err = _refused(capsys, "predict", directory, joints, "--out", strict, "--strict")
    assert "q.csv, line 2 (the first)" in err and "3 of 50" in err and not strict.exists()


def test_predict_says_nothing_of_poses_inside_the_calibrated_range(harmonic, tmp_path, capsys):
    directory, _ = harmonic
    joints = _joints_file(tmp_path / "q.csv", _kept_joints(directory)[:20])
    capsys.readouterr()
    assert main(["predict", str(directory), str(joints), "--out", str(tmp_path / "p.csv"), "--strict"]) == 0
    assert "beyond" not in capsys.readouterr().err


def test_compensate_counts_commands_beyond_the_calibrated_range_and_strict_refuses_them(harmonic, tmp_path,
                                                                                       capsys):
    directory, _ = harmonic
    model = CalibratedModel.load(directory)
    targets = tmp_path / "targets.csv"
    np.savetxt(targets, model.positions_mm(_beyond(directory, 6, 2)), delimiter=",", header="x,y,z",
               comments="")
    capsys.readouterr()
    assert main(["compensate", str(directory), str(targets), "--out", str(tmp_path / "c.csv")]) == 0
    err = capsys.readouterr().err
    commands = np.loadtxt(tmp_path / "c.csv", delimiter=",", comments="#", skiprows=2)[:, :6]
    calibrated = json.loads((directory / "model.json").read_text())["calibrated_range"]
    outside = (commands < calibrated["lower"]) | (commands > calibrated["upper"])
    assert "(q1, q2, q3, q4, q5;" in err  # joint 6's harmonics: not seen by a tool point on its axis
    beyond = np.flatnonzero(outside[:, :5].any(axis=1))
    assert len(beyond) >= 1 and f"{len(beyond)} of 6 targets beyond the calibrated range" in err
    err = _refused(capsys, "compensate", directory, targets, "--out", tmp_path / "strict.csv", "--strict")
    first = int(beyond[0])
    assert f"line {first + 2} (target {first + 1}, the first)" in err
    assert not (tmp_path / "strict.csv").exists()


def test_an_older_model_json_takes_the_range_from_poses_csv_and_says_so(harmonic, tmp_path, capsys):
    import shutil

    old = tmp_path / "old"
    shutil.copytree(harmonic[0], old)
    content = json.loads((old / "model.json").read_text())
    del content["calibrated_range"], content["scatter_mm"]
    content["schema_version"] = 3
    (old / "model.json").write_text(json.dumps(content))
    model = CalibratedModel.load(old)
    assert model.calibrated_range is None and model.measured_scatter_mm == content["sigma"]
    joints = _joints_file(tmp_path / "q.csv", _beyond(harmonic[0], 50, 4))
    capsys.readouterr()
    edited = "--accept-modified"  # model.json made older by hand: not the file report.json records
    assert main(["predict", str(old), str(joints), "--out", str(tmp_path / "p.csv"), edited]) == 0
    assert "4 of 50 poses" in (err := capsys.readouterr().err) and "poses.csv" in err
    assert main(["accuracy", "--calibration", str(old), "--json", edited]) == 0
    assert "kept rows of poses.csv" in json.loads(capsys.readouterr().out)["workspace"]


def test_accuracy_predicts_over_the_calibrated_range_unless_told_otherwise(harmonic, tmp_path, capsys):
    directory, q_heldout = harmonic

    def stated(*options):
        capsys.readouterr()
        assert main(["accuracy", "--calibration", str(directory), "--json", *options]) == 0
        return json.loads(capsys.readouterr().out)

    calibrated, limits = stated(), stated("--workspace", "limits")
    given = stated("--workspace", str(_joints_file(tmp_path / "q.csv", q_heldout)))
    assert "calibrated range (model.json)" in calibrated["workspace"] and "50 poses" in given["workspace"]
    # joint 2's harmonics extrapolated over its URDF limits: the model's error grows
    assert limits["model_error_rms_mm"] > 2 * calibrated["model_error_rms_mm"]
    for figures in (calibrated, limits, given):
        assert figures["model_error_rms_mm"] == figures["expected_heldout_rms_mm"]
        sigma = json.loads((directory / "model.json").read_text())["scatter_mm"]
        by_hand = np.sqrt(figures["model_error_rms_mm"] ** 2 + 3 * sigma**2)
        assert figures["heldout_measured_rms_mm"] == pytest.approx(by_hand, rel=1e-9)


def test_accuracy_refuses_an_unknown_workspace_in_one_line(harmonic, capsys):
    err = _refused(capsys, "accuracy", "--calibration", harmonic[0], "--workspace", "nowhere.csv")
    assert "nowhere.csv" in err


def test_predict_refuses_an_interval_that_is_not_a_probability(harmonic, tmp_path, capsys):
    joints = _joints_file(tmp_path / "q.csv", harmonic[1][:3])
    with pytest.raises(SystemExit) as stop:  # a usage error: argparse's exit 2, one line
        main(["predict", str(harmonic[0]), str(joints), "--out", str(tmp_path / "p.csv"), "--interval", "95"])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and len(err.strip().splitlines()) == 1
    assert "--interval" in err and "'95'" in err and not (tmp_path / "p.csv").exists()


def test_a_cameras_measured_accuracy_is_refused_in_one_line_naming_px(tmp_path, capsys):
    from identification.instruments import read_camera_info
    from identification.simulation import simulate_camera

    from .test_instruments import CAMERA_INFO, TARGETS_MM

    camera = tmp_path / "camera.yaml"
    camera.write_text(CAMERA_INFO)
    ex = simulate_camera(ErrorModel(load_robot()), TARGETS_MM, read_camera_info(camera), 60, 10, seed=3)
    write_measurements(tmp_path / "cal.csv", ex.calibration)
    assert main(["calibrate", str(tmp_path / "cal.csv"), "--out", str(tmp_path / "cal"),
                 "--camera", str(camera), "--model", "geometric"]) == 0
    err = _refused(capsys, "accuracy", "--calibration", tmp_path / "cal")
    assert " px" in err
    joints = _joints_file(tmp_path / "q.csv", ex.heldout.q_rad[:3])
    err = _refused(capsys, "predict", tmp_path / "cal", joints, "--out", tmp_path / "p.csv",
                   "--interval", "0.95")
    assert "--interval" in err and not (tmp_path / "p.csv").exists()


def test_a_malformed_calibrated_range_is_refused_naming_the_file_and_key(harmonic, tmp_path, capsys):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(harmonic[0], bad)
    content = json.loads((bad / "model.json").read_text())
    content["calibrated_range"]["lower"] = content["calibrated_range"]["lower"][:3]
    (bad / "model.json").write_text(json.dumps(content))
    joints = _joints_file(tmp_path / "q.csv", harmonic[1][:3])
    predict = ["predict", bad, joints, "--out", tmp_path / "p.csv", "--accept-modified"]
    for command in (["accuracy", "--calibration", bad, "--accept-modified"], predict):
        capsys.readouterr()
        assert main([str(a) for a in command]) == 2
        warning, error = capsys.readouterr().err.strip().splitlines()  # the edit accepted, then refused
        assert "model.json (used anyway" in warning and "model.json" in error and "calibrated_range" in error
    assert not (tmp_path / "p.csv").exists()
