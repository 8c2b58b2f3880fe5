"""A camera_info the projection would misread is refused in one line, and so are pixels
outside the image it describes (issue 19's small fallbacks)."""

from __future__ import annotations

import numpy as np
import pytest

from identification.cli import main
from identification.data import write_measurements
from identification.instruments import read_camera_info
from identification.kinematic_errors import ErrorModel
from identification.simulation import simulate_camera
from identification.workflow import load_robot
from ta40_pin.errors import CalibrationError

from .test_instruments import CAMERA_INFO, TARGETS_MM

K_ROW = "  data: [1200, 0, 640, 0, 1210, 480, 0, 0, 1]"


def _camera(tmp_path, text: str):
    path = tmp_path / "camera.yaml"
    path.write_text(text)
    return path


def test_a_skewed_camera_matrix_is_refused_since_opencv_would_ignore_the_skew(tmp_path):
    path = _camera(tmp_path, CAMERA_INFO.replace(K_ROW, "  data: [1200, 3.5, 640, 0, 1210, 480, 0, 0, 1]"))
    with pytest.raises(CalibrationError, match="skew"):
        read_camera_info(path)


def test_k_and_camera_matrix_that_differ_are_refused_and_equal_ones_read(tmp_path):
    same = _camera(tmp_path, CAMERA_INFO + "K: [1200, 0, 640, 0, 1210, 480, 0, 0, 1]\n")
    assert read_camera_info(same).matrix[0, 0] == 1200
    other = _camera(tmp_path, CAMERA_INFO + "K: [1100, 0, 640, 0, 1210, 480, 0, 0, 1]\n")
    with pytest.raises(CalibrationError, match="different camera matrices"):
        read_camera_info(other)


def test_pixels_outside_the_image_of_the_camera_info_are_refused_naming_line_and_column(tmp_path, capsys):
    """A 10 x 10 image size with pixels up to 1280 (the issue's case): one line, exit 2, no output."""
    intrinsics = read_camera_info(_camera(tmp_path, CAMERA_INFO))
    ex = simulate_camera(ErrorModel(load_robot()), TARGETS_MM, intrinsics, 40, 5, pixel_noise_px=0.5, seed=3)
    write_measurements(tmp_path / "cal.csv", ex.calibration)
    small = _camera(tmp_path, CAMERA_INFO.replace("image_width: 1280", "image_width: 10")
                    .replace("image_height: 960", "image_height: 10")
                    .replace(K_ROW, "  data: [12, 0, 5, 0, 12, 5, 0, 0, 1]"))
    capsys.readouterr()
    code = main(["calibrate", str(tmp_path / "cal.csv"), "--camera", str(small), "--out",
                 str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "outside camera 1's image (10 x 10 px" in err and ", line " in err and ", column u1" in err, err
    assert not (tmp_path / "out").exists()
    seen = np.isfinite(ex.calibration.readings)
    assert seen.any() and np.nanmax(ex.calibration.readings) > 10  # the pixels are the 1280 x 960 camera's
