"""A hostile user's inputs to the commands added in session 26 (simulate --images, calibrate
--camera-on-tool, report --history, detect --target image:...): each is refused in one line
naming the option or file, with exit status 2, before any work."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from identification.cli import main
from ta40_pin.errors import CalibrationError

from .test_board import CAMERA, write_camera_info


@pytest.fixture
def camera(tmp_path):
    write_camera_info(tmp_path / "cam.yaml", CAMERA)
    return tmp_path / "cam.yaml"


def refusal(capsys) -> str:
    """The one line of the refusal just printed."""
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and "Traceback" not in error, error
    return error


def test_simulate_images_refuses_more_images_than_it_can_hold(tmp_path, camera, capsys):
    """--poses 1000000 with --images would render 400 GB of images into memory: refused, with the
    most this camera allows, and nothing written."""
    assert main(["simulate", "--images", str(tmp_path / "sim"), "--camera", str(camera),
                 "--poses", "1000000"]) == 2
    assert "1,000,020 images of 800 x 500 px" in refusal(capsys) and not (tmp_path / "sim").exists()
    assert main(["simulate", "--images", str(tmp_path / "sim"), "--camera", str(camera),
                 "--poses", "2480", "--heldout", "21"]) == 2
    assert "at most 2,500 with this camera" in refusal(capsys)


def test_simulate_images_refuses_a_camera_too_large_to_render(tmp_path, capsys):
    from dataclasses import replace

    write_camera_info(tmp_path / "big.yaml", replace(CAMERA, width=100_000, height=100_000))
    assert main(["simulate", "--images", str(tmp_path / "sim"), "--camera", str(tmp_path / "big.yaml"),
                 "--poses", "2", "--heldout", "1"]) == 2
    assert f"--camera {tmp_path / 'big.yaml'}: images of 100000 x 100000 px" in refusal(capsys)


def test_simulate_images_prints_a_board_of_metres_coarser_instead_of_asking_for_77_gb(tmp_path, camera):
    """A board 35 m wide at 8 px per mm was a 280,000 px print (OpenCV: 'Failed to allocate 76800000000
    bytes', an internal error); the print is now at most 8000 px a side."""
    board = "charuco:squares=7x5,square_mm=5000,marker_mm=3000,dictionary=5X5_100"
    assert main(["simulate", "--images", str(tmp_path / "sim"), "--camera", str(camera), "--poses", "2",
                 "--heldout", "1", "--board", board, "--distance-mm", "10000"]) == 0
    assert (tmp_path / "sim" / "image_0002.png").is_file()


def test_a_marker_too_small_for_its_square_is_refused_naming_both(tmp_path, camera, capsys):
    """marker_mm=22 in squares of 5000 mm is under a pixel in the print (an OpenCV assertion)."""
    board = "charuco:squares=7x5,square_mm=5000,marker_mm=22,dictionary=5X5_100"
    assert main(["simulate", "--images", str(tmp_path / "sim"), "--camera", str(camera), "--poses", "2",
                 "--heldout", "1", "--board", board]) == 2
    assert "marker_mm=22 must be positive and smaller than square_mm=5000, and at least a tenth" in refusal(
        capsys)


def test_a_board_whose_default_distance_is_out_of_range_asks_for_distance_mm(tmp_path, camera, capsys):
    """1 mm squares put the default camera 31 mm from the flange, where it 'hardly sees the board:
    place it farther' (no option named); now the range of --distance-mm is checked, and it is named."""
    board = "charuco:squares=7x5,square_mm=1,marker_mm=0.5,dictionary=5X5_100"
    assert main(["simulate", "--images", str(tmp_path / "sim"), "--camera", str(camera), "--poses", "2",
                 "--heldout", "1", "--board", board]) == 2
    assert "its 1 mm squares put the camera 31 mm from the flange" in refusal(capsys)


@pytest.mark.parametrize("command", [["history", "h.db", "--diff"], ["report", "cal", "--history", "h.db"]])
def test_a_tolerance_beyond_a_metre_is_refused_before_the_database_is_read(command, tmp_path, capsys):
    """--tolerance-mm 1e308 was accepted, and overflowed report's trend drawing."""
    for value, message in (("1e308", "must be at most 1000 mm, got 1e308"), ("0", "must be a positive")):
        with pytest.raises(SystemExit) as exit_status:
            main([*command, "--tolerance-mm", value])
        assert exit_status.value.code == 2 and f"argument --tolerance-mm: {message}" in refusal(capsys)


def test_a_target_json_point_beyond_10_km_is_refused_naming_the_file_and_point(tmp_path):
    """xyz_mm 1e308 was read, and refused later as '24 points on one line', naming no file."""
    import json

    from identification.images import read_target_file
    from ta40_pin.errors import CalibrationError

    points = [{"id": i, "xyz_mm": [30.0 * i, 30.0 * (i % 2), 0.0]} for i in range(4)]
    points[2]["xyz_mm"][0] = 1e308
    (tmp_path / "target.json").write_text(json.dumps({"points": points,
                                                      "image_size": {"width": 800, "height": 500}}))
    with pytest.raises(CalibrationError, match=r"target.json: point 2's xyz_mm \[1e\+308, 0.0, 0.0\] is "):
        read_target_file(tmp_path / "target.json")


def test_simulate_images_refusals_of_its_output_name_images_not_out(tmp_path, camera, capsys):
    """An --images DIR that is a file (or an input's directory) is refused naming --images, the
    option the user gave (it said "choose another --out"); simulate's own --out is unchanged."""
    existing = tmp_path / "taken.txt"
    existing.write_text("a user's file\n")
    assert main(["simulate", "--images", str(existing), "--camera", str(camera), "--poses", "2",
                 "--heldout", "1"]) == 2
    error = refusal(capsys)
    assert "choose another --images" in error and "--out" not in error, error
    assert existing.read_text() == "a user's file\n"
    assert main(["simulate", "--out", str(existing)]) == 2
    assert "choose another --out" in refusal(capsys)


# ---- model.json's targets.intrinsics and hand_eye, hand-edited ----------------------------------

P = 2
"""Identified parameters of the hand-edited blocks below (their covariance's size)."""


def _intrinsics(**changes) -> dict:
    """targets.intrinsics of fx, fy beside a (P + 3) x (P + 3) targets.covariance, as written."""
    block = {"names": ["fx", "fy"], "values": [800.0, 790.0], "cross": [[0.0, 0.0]] * (P + 3),
             "covariance": [[4.0, 1.0], [1.0, 4.0]]}
    return {**block, **changes}


def _hand_eye(**changes) -> dict:
    size = P + 6
    block = {"names": [f"camera.{a}" for a in ("trans_x", "trans_y", "trans_z", "rot_x", "rot_y", "rot_z")],
             "values": [0.0, 0.0, 100.0, 0.0, 0.0, 0.0],
             "board_points_mm": [[0.0, 0.0, 0.0], [30.0, 0.0, 0.0]],
             "covariance": [[1.0 if i == j else 0.0 for j in range(size)] for i in range(size)]}
    return {**block, **changes}


def _refused(read, content, size, key: str) -> str:
    with pytest.raises(CalibrationError) as refused:
        read(content, size, Path("cal/model.json"))
    message = str(refused.value)
    assert "cal/model.json" in message and key in message and "\n" not in message, message
    return message


def test_the_blocks_as_written_are_read():
    from identification.estimated_intrinsics import read_estimated_intrinsics
    from identification.hand_eye_record import read_hand_eye

    assert read_estimated_intrinsics(_intrinsics(), np.eye(P + 3), Path("m.json")).names == ("fx", "fy")
    assert read_hand_eye(_hand_eye(), P, Path("m.json")).board_points_mm.shape == (2, 3)


@pytest.mark.parametrize("changes", [
    {"values": [-800.0, 790.0]}, {"values": [0.0, 790.0]},  # a focal length is positive
    {"names": ["fx", "fz"]}, {"names": ["fx", "fx"]}, {"names": "fx"},  # names of OpenCV's terms, once each
    {"values": [[800.0, 790.0]]}, {"covariance": [4.0, 1.0, 1.0, 4.0]},  # shapes as written, not reshaped
    {"cross": [[float("nan"), 0.0]] + [[0.0, 0.0]] * (P + 2)},
    {"cross": [[50.0, 50.0]] + [[0.0, 0.0]] * (P + 2)},  # with targets.covariance (I): not PSD
    {"covariance": [[4.0, 1.0], [2.0, 4.0]]}, {"covariance": [[4.0, 5.0], [5.0, 4.0]]},
    {"covariance": [[4.0, float("nan")], [float("nan"), 4.0]]},
], ids=["negative-fx", "zero-fx", "unknown-name", "twice-a-name", "names-a-string", "values-nested",
        "covariance-flat", "cross-nan", "joint-not-psd", "not-symmetric", "not-psd", "covariance-nan"])
def test_a_hand_edited_intrinsics_block_is_refused_naming_file_and_key(changes):
    from identification.estimated_intrinsics import read_estimated_intrinsics

    _refused(read_estimated_intrinsics, _intrinsics(**changes), np.eye(P + 3), "targets.intrinsics")


@pytest.mark.parametrize("changes", [
    {"board_points_mm": [[0.0, 0.0], [30.0, 0.0], [0.0, 30.0]]},  # (3, 2): not K x 3
    {"board_points_mm": [0.0, 0.0, 0.0, 30.0, 0.0, 0.0]}, {"values": [[0.0, 0.0, 100.0], [0.0, 0.0, 0.0]]},
    {"covariance": [1.0] * (P + 6) ** 2}, {"covariance": None}, {"values": [0.0] * 5 + [float("nan")]},
    {"covariance": [[1.0 if i == j else (2.0 if (i, j) == (0, 1) else 0.0) for j in range(P + 6)]
                    for i in range(P + 6)]},
    {"covariance": [[-1.0 if i == j == 0 else float(i == j) for j in range(P + 6)] for i in range(P + 6)]},
], ids=["points-k-by-2", "points-flat", "values-nested", "covariance-flat", "covariance-null", "values-nan",
        "not-symmetric", "not-psd"])
def test_a_hand_edited_hand_eye_block_is_refused_naming_file_and_key(changes):
    from identification.hand_eye_record import read_hand_eye

    _refused(read_hand_eye, _hand_eye(**changes), P, "hand_eye")


@pytest.mark.parametrize("covariance", [
    [[1.0, 2.0], [0.0, 1.0]], [[-1.0, 0.0], [0.0, 1.0]], [[float("nan"), 0.0], [0.0, 1.0]]],
    ids=["not-symmetric", "not-psd", "nan"])
def test_a_hand_edited_targets_covariance_is_refused_naming_file_and_key(covariance):
    """targets.covariance (the identified parameters', then the targets' offsets): checked as
    model.json's own covariance is."""
    from identification.calibrated_model import _read_targets

    size = 2  # no target: the identified parameters' covariance alone
    content = {"names": [], "offsets_mm": [], "covariance": covariance}
    _refused(lambda c, s, p: _read_targets(c, s, p), content, size, "targets")


@pytest.mark.parametrize("given", ["no-such-dir", "no-such.urdf"])
def test_validate_of_a_calibration_that_is_not_there_names_it(tmp_path, capsys, given):
    """validate CALIBRATED HELDOUT with no such CALIBRATED said 'nominal.urdf: not found' (a file
    beside it the user never named); it names CALIBRATED."""
    held = tmp_path / "held.csv"
    held.write_text("q1,q2,q3,q4,q5,q6,x,y,z\n0,0,0,0,0,0,1,2,3\n")
    assert main(["validate", str(tmp_path / given), str(held)]) == 2
    error = refusal(capsys)
    assert f"error: {tmp_path / given}: not found" in error and "nominal.urdf" not in error, error
