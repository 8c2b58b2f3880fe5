"""From images to pixels: ChArUco boards rendered at known poses through a distorting camera
(identification.images.render), found by the detector (identification.images.detect) and
compared with the rendered truth; IMAGES.csv -> pixels.csv + target.json, read by the
camera instrument.

Measured here (960 x 600 px, f = 1000 px, k1 = -0.12; board 7x5 of 30 mm at 0.4-0.55 m): the
corner error against the truth is about 0.08 px RMS on clean renders (asserted < 0.12 px), and
about 0.06-0.1 px with a 1.2 px blur, noise of 4 grey levels and a 40% uneven light (< 0.2 px).
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
import shutil

import numpy as np
import pytest

from identification.data import DataFileError, read_measurements
from identification.estimation import Registration
from identification.images import (
    CharucoTarget,
    RenderOptions,
    TargetMismatchError,
    detect_charuco,
    detect_images,
    detect_target,
    parse_target_spec,
    render_target,
    write_image_set,
)
from identification.images.detect import Detection, homography_check
from identification.instruments.camera import CameraIntrinsics
from identification.outputs import OutputExistsError
from ta40_pin.errors import CalibrationError, ParameterError

SPEC = "charuco:squares=7x5,square_mm=30,marker_mm=22,dictionary=5X5_100"
CAMERA = CameraIntrinsics(np.array([[1000.0, 0.0, 480.0], [0.0, 1000.0, 300.0], [0.0, 0.0, 1.0]]),
                          np.array([-0.12, 0.05, 0.0008, -0.0004, 0.0]), 960, 600)
CENTRE_MM = np.array([105.0, 75.0, 0.0])  # the board's centre in its frame


def board_pose(rotation_vector, centre_in_camera_mm) -> Registration:
    """Camera <- board with the board's centre at ``centre_in_camera_mm``."""
    import cv2

    rotation = cv2.Rodrigues(np.asarray(rotation_vector, float))[0]
    return Registration(rotation, np.asarray(centre_in_camera_mm, float) - rotation @ CENTRE_MM)


CLEAN_POSES = [board_pose([0.1, -0.2, 0.05], [0.0, 0.0, 450.0]),
               board_pose([-0.5, 0.3, 0.4], [-60.0, 40.0, 520.0]),
               board_pose([0.3, 0.5, -0.2], [50.0, -30.0, 480.0])]
OUTSIDE_POSE = board_pose([0.05, 0.1, 0.0], [189.0, 0.0, 450.0])  # centre at u = 900 of 960
EMPTY_POSE = board_pose([0.0, 0.0, 0.0], [2000.0, 0.0, 450.0])  # far right of the view: nothing seen


def rms(detection: Detection, truth: np.ndarray) -> float:
    error = detection.corners_px - truth[detection.ids]
    return float(np.sqrt(np.mean(np.sum(error ** 2, axis=1))))


@pytest.fixture(scope="module")
def target() -> CharucoTarget:
    return parse_target_spec(SPEC)


@pytest.fixture(scope="module")
def image_set(target, tmp_path_factory):
    """image_0001-3: clean poses; 0004: partly outside the view; 0005: no board in the view."""
    poses = CLEAN_POSES + [OUTSIDE_POSE, EMPTY_POSE]
    rendered = [render_target(target, CAMERA, pose, RenderOptions(seed=i)) for i, pose in enumerate(poses)]
    q = np.arange(len(poses) * 6, dtype=float).reshape(-1, 6) / 10.0
    out = write_image_set(tmp_path_factory.mktemp("images") / "set", target, CAMERA, rendered, poses, q)
    return out, rendered


@pytest.fixture(scope="module")
def detected(image_set, target, tmp_path_factory):
    out = tmp_path_factory.mktemp("detected") / "det"
    return detect_images(image_set[0] / "images.csv", SPEC, out, workers=1), out


def test_clean_renders_are_detected_to_about_a_tenth_of_a_pixel(image_set, target):
    for image in image_set[1][:3]:
        detection = detect_charuco(image.image, target)
        assert list(detection.ids) == list(range(24))
        assert rms(detection, image.corners_px) < 0.12


def test_blur_noise_and_uneven_light_keep_the_corners_within_two_tenths(target):
    options = RenderOptions(blur_px=1.2, noise=4.0, light=0.4, seed=3)
    image = render_target(target, CAMERA, CLEAN_POSES[1], options)
    detection = detect_charuco(image.image, target)
    assert len(detection.ids) == 24
    assert rms(detection, image.corners_px) < 0.2


def test_a_render_is_the_same_for_the_same_seed_and_its_noise_changes_with_it(target):
    small = CameraIntrinsics(np.array([[300.0, 0.0, 160.0], [0.0, 300.0, 100.0], [0.0, 0.0, 1.0]]),
                             np.zeros(5), 320, 200)
    pose = board_pose([0.0, 0.0, 0.0], [0.0, 0.0, 450.0])
    first, again, other = (render_target(target, small, pose, RenderOptions(noise=3.0, seed=s)).image
                           for s in (1, 1, 2))
    np.testing.assert_array_equal(first, again)
    assert (first != other).any()


def test_a_board_partly_outside_the_view_gives_the_corners_inside_and_empty_cells_for_the_rest(
        detected, image_set):
    truth = image_set[1][3].corners_px
    inside = np.flatnonzero(np.isfinite(truth[:, 0]))
    assert 0 < len(inside) < 24
    result, out = detected
    row = result.pixels[3].reshape(-1, 2)
    seen = np.flatnonzero(np.isfinite(row[:, 0]))
    assert set(seen) <= set(inside) and len(seen) >= len(inside) // 2
    assert np.sqrt(np.mean(np.sum((row[seen] - truth[seen]) ** 2, axis=1))) < 0.15
    cells = (out / "pixels.csv").read_text().splitlines()[4].split(",")[6:]
    assert [cells[2 * k] == "" for k in range(24)] == [k not in seen for k in range(24)]


def test_pixels_csv_has_a_row_per_image_in_order_and_a_skipped_image_keeps_an_empty_row(
        detected, image_set, caplog):
    result, out = detected
    lines = (out / "pixels.csv").read_text().splitlines()
    header = [f"q{j}" for j in range(1, 7)] + [f"{a}{k}" for k in range(1, 25) for a in "uv"]
    assert lines[0] == ",".join(header)
    assert len(lines) == 6
    images = (image_set[0] / "images.csv").read_text().splitlines()
    for line, image_line in zip(lines[1:], images[1:]):
        assert line.split(",")[:6] == image_line.split(",")[1:]  # the joints as written
    assert lines[5].split(",")[6:] == [""] * 48  # image_0005: no board
    for i in range(3):
        np.testing.assert_allclose(result.pixels[i].reshape(-1, 2), image_set[1][i].corners_px, atol=0.5)


def test_a_skipped_image_is_warned_by_name(image_set, tmp_path, caplog):
    with caplog.at_level(logging.WARNING, logger="identification.images.detect"):
        detect_images(image_set[0] / "images.csv", SPEC, tmp_path / "det", workers=1)
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "image_0005.png" in warnings[0] and "no point" in warnings[0]


def test_target_json_holds_the_board_geometry_image_size_and_the_report(detected, target):
    _, out = detected
    record = json.loads((out / "target.json").read_text())
    points = record["points"]
    assert [p["id"] for p in points] == list(range(24))
    xyz = np.array([p["xyz_mm"] for p in points])
    np.testing.assert_allclose(xyz[0], [30.0, 30.0, 0.0])
    np.testing.assert_allclose(np.diff(xyz[:6, 0]), 30.0)  # along a row: square_mm
    np.testing.assert_allclose(xyz[6] - xyz[0], [0.0, 30.0, 0.0])  # the next row
    assert (xyz[:, 2] == 0).all()
    assert record["image_size"] == {"width": 960, "height": 600}
    assert record["target"] == SPEC
    report = record["images"]
    assert [r["image"] for r in report] == [f"image_{i:04d}.png" for i in range(1, 6)]
    assert [r["points_found"] for r in report[:3]] == [24, 24, 24]
    assert all(0 < r["homography_rms_px"] < 3.0 for r in report[:4])  # the lens's distortion
    assert report[4]["points_found"] == 0 and report[4]["homography_rms_px"] is None
    assert record["rejected"] == [{"image": "image_0005.png", "line": 6,
                                   "reason": "no point of the target found"}]


def test_target_json_is_read_back_for_calibrate_and_a_bad_one_is_named(detected, target, tmp_path):
    from identification.images import read_target_file

    _, out = detected
    read = read_target_file(out / "target.json")
    assert list(read.ids) == list(range(24)) and (read.width, read.height) == (960, 600)
    np.testing.assert_array_equal(read.points_mm, target.points_mm())
    (tmp_path / "bad.json").write_text('{"points": [{"id": 0}], "image_size": {"width": 1, "height": 1}}')
    with pytest.raises(CalibrationError, match=re.escape("bad.json: not a target.json written by detect")):
        read_target_file(tmp_path / "bad.json")
    with pytest.raises(CalibrationError, match="no such file"):
        read_target_file(tmp_path / "none.json")


def test_rows_follow_the_csv_order_and_workers_give_the_serial_result(image_set, detected, tmp_path):
    source, _ = image_set
    rows = (source / "images.csv").read_text().splitlines()
    shutil.copytree(source, tmp_path / "set")
    order = [3, 1, 5, 2, 4] * 2  # 10 images: the pool is used
    (tmp_path / "set" / "images.csv").write_text("\n".join([rows[0]] + [rows[i] for i in order]) + "\n")
    serial = detect_images(tmp_path / "set" / "images.csv", SPEC, tmp_path / "one", workers=1)
    pooled = detect_images(tmp_path / "set" / "images.csv", SPEC, tmp_path / "two", workers=2)
    np.testing.assert_array_equal(serial.pixels, pooled.pixels)
    np.testing.assert_array_equal(serial.pixels, detected[0].pixels[[i - 1 for i in order]])
    assert (tmp_path / "one" / "pixels.csv").read_text() == (tmp_path / "two" / "pixels.csv").read_text()


def test_input_images_are_never_modified_and_an_output_is_not_replaced_without_force(image_set, tmp_path):
    source, _ = image_set
    digest = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(source.iterdir())}
    detect_images(source / "images.csv", SPEC, tmp_path / "det", workers=1)
    with pytest.raises(OutputExistsError):
        detect_images(source / "images.csv", SPEC, tmp_path / "det", workers=1)
    detect_images(source / "images.csv", SPEC, tmp_path / "det", workers=1, force=True)
    assert digest == {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(source.iterdir())}
    with pytest.raises(CalibrationError, match="input of this command"):
        detect_images(source / "images.csv", SPEC, source, workers=1, force=True)


def test_rendered_and_detected_directories_are_outputs_the_policy_recognises(image_set, detected, tmp_path):
    from identification.outputs import OUTPUT_KINDS, recognise_output

    assert recognise_output(image_set[0]) is OUTPUT_KINDS["render"]
    assert recognise_output(detected[1]) is OUTPUT_KINDS["detect"]
    shutil.copytree(image_set[0], tmp_path / "set")
    (tmp_path / "set" / "notes.txt").write_text("mine")
    assert recognise_output(tmp_path / "set") is None  # a file detect did not write: never replaced
    truth = json.loads((image_set[0] / "render.json").read_text())
    assert truth["target"] == SPEC and len(truth["images"]) == 5 and truth["camera"]["width"] == 960
    np.testing.assert_allclose(np.array(truth["images"][0]["corners_px"]), image_set[1][0].corners_px)


def _csv_with(image_set, tmp_path, third: str) -> str:
    shutil.copytree(image_set[0], tmp_path / "set")
    rows = (tmp_path / "set" / "images.csv").read_text().splitlines()
    rows[3] = third + rows[3][rows[3].index(","):]
    (tmp_path / "set" / "images.csv").write_text("\n".join(rows) + "\n")
    return str(tmp_path / "set" / "images.csv")


def test_a_missing_image_is_one_error_naming_the_csv_line(image_set, tmp_path):
    path = _csv_with(image_set, tmp_path, "gone.png")
    with pytest.raises(DataFileError, match=re.escape("images.csv, line 4, column image: image 'gone.png': "
                                                      "no such file")):
        detect_images(path, SPEC, tmp_path / "det", workers=1)
    assert not (tmp_path / "det").exists()


def test_an_unreadable_image_is_one_error_naming_the_csv_line(image_set, tmp_path):
    path = _csv_with(image_set, tmp_path, "notes.png")
    (tmp_path / "set" / "notes.png").write_text("not an image")
    message = "line 4, column image: image 'notes.png' cannot be read as an image"
    with pytest.raises(DataFileError, match=re.escape(message)):
        detect_images(path, SPEC, tmp_path / "det", workers=1)
    assert not (tmp_path / "det").exists()


@pytest.mark.parametrize("csv, message", [
    ("photo,q1\na.png,0\n", "header must be image,q1,...,qn"),
    ("image,q1,q2\nimage_0001.png,0\n", "line 2: expected 3 cells, found 2"),
    ("image,q1\nimage_0001.png,zero\n", "line 2, column q1: 'zero' is not a finite number"),
    ("image,q1\n", "a header but no images"),
])
def test_a_bad_images_csv_is_one_error_naming_the_line(image_set, tmp_path, csv, message):
    shutil.copytree(image_set[0], tmp_path / "set")
    (tmp_path / "set" / "bad.csv").write_text(csv)
    with pytest.raises(DataFileError, match=re.escape(message)):
        detect_images(tmp_path / "set" / "bad.csv", SPEC, tmp_path / "det", workers=1)


@pytest.mark.parametrize("spec, message", [
    ("charuco:squares=7x5,square_mm=30,marker_mm=22", "key 'dictionary' is missing"),
    ("charuco:squares=7x5,square_mm=30,marker_mm=22,dictionary=5X5_100,size=3", "unknown key 'size'"),
    ("charuco:squares=7by5,square_mm=30,marker_mm=22,dictionary=5X5_100", "key 'squares' must be"),
    ("charuco:squares=7x5,square_mm=thirty,marker_mm=22,dictionary=5X5_100",
     "key 'square_mm' must be a number"),
    ("charuco:squares=7x5,square_mm=30,marker_mm=32,dictionary=5X5_100", "marker_mm=32 must be positive and "
                                                                        "smaller than square_mm=30"),
    ("charuco:squares=7x5,square_mm=30,marker_mm=22,dictionary=5X5_9", "dictionary='5X5_9' is not an OpenCV"),
    ("charuco:squares=20x20,square_mm=30,marker_mm=22,dictionary=4X4_50", "needs 200 markers"),
    ("charuco:squares=7x5,square_mm=30,square_mm=30,marker_mm=22,dictionary=5X5_100",
     "'square_mm' is given twice"),
    ("aruco:squares=7x5", "must start with one of charuco"),
])
def test_a_bad_target_spec_is_one_parameter_error_naming_the_key(spec, message):
    with pytest.raises(ParameterError, match=re.escape(message)) as error:
        parse_target_spec(spec)
    assert "\n" not in str(error.value)


def test_a_spec_round_trips_and_its_board_is_opencvs(target):
    assert parse_target_spec(target.spec) == target
    np.testing.assert_allclose(target.points_mm(), target.board().getChessboardCorners())


@pytest.mark.parametrize("spec, message", [
    ("charuco:squares=7x5,square_mm=30,marker_mm=22,dictionary=6X6_250",
     "0 points and 0 markers of DICT_6X6_250"),
    ("charuco:squares=5x4,square_mm=30,marker_mm=22,dictionary=5X5_100", "with ids beyond this board's 0-9"),
])
def test_a_spec_that_does_not_match_the_images_is_refused_with_what_was_found(image_set, tmp_path, spec,
                                                                              message):
    with pytest.raises(TargetMismatchError, match=re.escape(message)):
        detect_images(image_set[0] / "images.csv", spec, tmp_path / "det", workers=1)
    assert not (tmp_path / "det").exists()


def test_too_few_corners_or_corners_on_one_line_give_no_homography(target):
    def detection(ids):
        ids = np.asarray(ids)
        return Detection(ids, target.points_mm()[ids, :2] * 2.0, 1, 0, (960, 600))

    assert homography_check(target, detection([0, 1, 7]))[1] == "3 corner(s) found: a homography needs 4"
    assert "on one line" in str(homography_check(target, detection([0, 1, 2, 3, 4]))[1])
    rms_px, why = homography_check(target, detection([0, 1, 6, 7]))
    assert why is None and rms_px is not None and rms_px < 1e-9


def test_pixels_csv_is_a_camera_file_whose_skipped_rows_are_left_out(detected):
    from identification.instruments import CameraMeasurement
    from identification.kinematic_errors import ErrorModel
    from ta40_pin import load_ta40

    result, out = detected
    data = read_measurements(out / "pixels.csv", 6)
    assert data.kind == "camera" and data.readings is not None and data.readings.shape == (4, 48)
    assert data.lines == (2, 3, 4, 5)  # line 6, image_0005: no pixel
    np.testing.assert_allclose(data.readings, result.pixels[:4], atol=1e-4, equal_nan=True)
    points = np.array([p["xyz_mm"] for p in json.loads((out / "target.json").read_text())["points"]])
    model = CameraMeasurement.for_data(ErrorModel(load_ta40()), data, intrinsics=CAMERA,
                                       design_offsets_mm=points)
    assert model.count == 24


def test_images_of_a_board_on_a_simulated_arm_calibrate_the_arm_to_the_detectors_noise(target, tmp_path):
    """A board on the TA-40's flange (its pose fixed in the tool frame), a camera fixed in the cell
    1.2 m away (800 x 500 px, f = 1000 px, distorting); joints -> the true arm's flange (with
    errors) -> board pose in the camera -> image -> detect -> pixels.csv. The camera instrument,
    at the true arm, camera pose and corner offsets in the tool frame, predicts the detected
    pixels to the detector's accuracy; started from the robot-world/hand-eye solution
    (identification.images.handeye, the nominal arm) its fit converges there: measured 0.077 px
    per coordinate (noise scale 0.77 of the 0.1 px stated)."""
    from identification.estimation import fit_data
    from identification.images.handeye import board_on_tool
    from identification.images.render import poses_on_arm
    from identification.instruments import CameraMeasurement
    from identification.kinematic_errors import ErrorModel
    from identification.simulation import look_at, random_errors
    from ta40_pin import load_ta40

    em = ErrorModel(load_ta40())
    rng = np.random.default_rng(0)
    true_x = random_errors(em, rng, 1.0, 0.2)
    camera_info = CameraIntrinsics(np.array([[1000.0, 0.0, 400.0], [0.0, 1000.0, 250.0], [0.0, 0.0, 1.0]]),
                                   CAMERA.distortion, 800, 500)
    q0 = np.array([0.3, -0.6, 0.9, 0.2, 0.5, 0.1])
    flange0 = em.placements(true_x, q0[None])[0]
    direction = np.array([0.6, 0.6, 0.52]) / np.linalg.norm([0.6, 0.6, 0.52])
    camera = look_at(flange0[:3, 3] + 1200.0 * direction, flange0[:3, 3])
    rotation_tb = flange0[:3, :3].T @ camera.rotation.T  # the board faces the camera at q0
    board_in_tool = Registration(rotation_tb, -rotation_tb @ CENTRE_MM + np.array([0.0, 0.0, 80.0]))
    q = q0 + rng.uniform(-0.2, 0.2, (24, 6))
    poses = poses_on_arm(em, true_x, q, camera, board_in_tool)
    rendered = [render_target(target, camera_info, pose, RenderOptions(noise=2.0, seed=i))
                for i, pose in enumerate(poses)]
    write_image_set(tmp_path / "set", target, camera_info, rendered, poses, q)
    detect_images(tmp_path / "set" / "images.csv", SPEC, tmp_path / "det", workers=1)
    data = read_measurements(tmp_path / "det" / "pixels.csv", 6)
    assert len(data) >= 20 and np.isfinite(data.readings).mean() > 0.9
    record = json.loads((tmp_path / "det" / "target.json").read_text())
    points = np.array([p["xyz_mm"] for p in record["points"]])
    true_offsets = board_in_tool.apply(points)  # each corner in the tool frame
    model = CameraMeasurement.for_data(em, data, intrinsics=camera_info, design_offsets_mm=true_offsets)
    residual = model.linearize(em, true_x, true_offsets.ravel(), camera, data).residual
    seen = np.isfinite(data.readings)
    assert np.sqrt(np.mean(residual[seen] ** 2)) < 0.12  # px per coordinate

    start = board_on_tool(em, data.q_rad, data.readings, points, camera_info)
    assert start.views == len(data)

    class FromHandEye(CameraMeasurement):
        def register(self, em, data, nominal_mm=None):
            return start.camera

        def initial_instrument(self, em, data, registration):
            return start.offsets_mm(points).ravel()

    result, _ = fit_data(em, data, FromHandEye(camera_info, 24, 0.1, start.offsets_mm(points)))
    assert result.converged and 0.5 < result.noise_scale < 1.2


@pytest.fixture(scope="module")
def poster(tmp_path_factory):
    """A textured reference image (blurred noise and discs, 400 x 300 px), printed 240 mm wide."""
    import cv2

    from identification.images.render import texture

    path = tmp_path_factory.mktemp("poster") / "poster.png"
    cv2.imwrite(str(path), texture(400, 300, seed=0))
    return path


def test_an_image_target_is_found_by_sift_and_ransac_to_a_quarter_pixel(poster, tmp_path):
    """Its grid points, mapped by local homographies of the RANSAC inliers, against the truth:
    measured 0.12-0.23 px RMS (clean and realistic renders at the clean poses)."""
    target = parse_target_spec(f"image:{poster},width_mm=240")
    assert target.size_mm == (240.0, 180.0) and len(target.ids) == 20
    centre = np.r_[np.array(target.size_mm) / 2, 0.0]
    poses = [Registration(p.rotation, p.translation_mm + p.rotation @ (CENTRE_MM - centre))
             for p in CLEAN_POSES[:2]]
    rendered = [render_target(target, CAMERA, pose, RenderOptions(blur_px=1.0, noise=3.0, light=0.4, seed=i))
                for i, pose in enumerate(poses)]
    for image in rendered:
        detection = detect_target(image.image, target)
        assert len(detection.ids) == 20 and detection.features > 100
        assert rms(detection, image.corners_px) < 0.35
    write_image_set(tmp_path / "set", target, CAMERA, rendered, poses, np.zeros((2, 6)))
    detect_images(tmp_path / "set" / "images.csv", target, tmp_path / "det", workers=1)
    record = json.loads((tmp_path / "det" / "target.json").read_text())
    assert record["kind"] == "image" and record["target"] == target.spec
    np.testing.assert_allclose([p["xyz_mm"] for p in record["points"]][:2],
                               [[24.0, 22.5, 0.0], [72.0, 22.5, 0.0]])
    with pytest.raises(TargetMismatchError, match=re.escape("0 points and")):
        detect_images(tmp_path / "set" / "images.csv", SPEC.replace("5X5_100", "6X6_250"), tmp_path / "no",
                      workers=1)


@pytest.mark.parametrize("spec, message", [
    ("image:missing.png,width_mm=200", "reference image 'missing.png': no such file"),
    ("image:width_mm=200", "the reference image comes first"),
    ("image:{poster}", "key 'width_mm' is missing"),
    ("image:{poster},width_mm=-3", "width_mm=-3 must be a positive length"),
    ("image:{poster},width_mm=1e308", "width_mm=1e+308 must be a positive length of at most 10,000 mm"),
    ("charuco:squares=7x5,square_mm=1e308,marker_mm=22,dictionary=5X5_100",
     "square_mm=1e+308 must be a positive length of at most 10,000 mm"),
    ("circle:diameter_mm=1e5", "diameter_mm=100000 must be a positive length of at most 10,000 mm"),
])
def test_a_bad_image_target_spec_is_one_parameter_error(poster, spec, message):
    with pytest.raises(ParameterError, match=re.escape(message)):
        parse_target_spec(spec.format(poster=poster))


@pytest.mark.parametrize("tilt_deg", [0.0, 20.0, 45.0, 60.0])
def test_a_circle_centre_is_the_ellipse_centre_off_the_true_centre_by_the_stated_perspective_bias(tilt_deg):
    """identification.images.circle: delta = f r^2 sin cos / (Z^2 - r^2 sin^2), here up to 1.25 px."""
    import cv2

    target = parse_target_spec("circle:diameter_mm=50")
    pinhole = CameraIntrinsics(CAMERA.matrix, np.zeros(5), CAMERA.width, CAMERA.height)
    tilt = np.deg2rad(tilt_deg)
    pose = Registration(cv2.Rodrigues(np.array([0.0, tilt, 0.0]))[0], np.array([0.0, 0.0, 500.0]))
    image = render_target(target, pinhole, pose, RenderOptions(blur_px=1.0, noise=3.0, light=0.4))
    detection = detect_target(image.image, target)
    assert detection.ellipse_px is not None
    bias_px = 1000.0 * 25.0 ** 2 * np.sin(tilt) * np.cos(tilt) / (500.0 ** 2 - 25.0 ** 2 * np.sin(tilt) ** 2)
    np.testing.assert_allclose(detection.corners_px[0] - image.corners_px[0], [bias_px, 0.0], atol=0.1)
    assert detection.ellipse_px[0] == pytest.approx(50.0, abs=0.5)  # f r / Z
    assert detection.ellipse_px[1] == pytest.approx(50.0 * np.cos(tilt), abs=0.6)


def test_a_circle_target_writes_one_point_and_its_ellipse(tmp_path):
    target = parse_target_spec("circle:diameter_mm=50")
    poses = [board_pose([0.0, 0.3, 0.0], CENTRE_MM), Registration(np.eye(3), np.array([0.0, 0.0, -500.0]))]
    poses[0] = Registration(poses[0].rotation, np.array([20.0, 10.0, 500.0]))  # the second: behind the camera
    rendered = [render_target(target, CAMERA, pose) for pose in poses]
    write_image_set(tmp_path / "set", target, CAMERA, rendered, poses, np.zeros((2, 6)))
    result = detect_images(tmp_path / "set" / "images.csv", target, tmp_path / "det", workers=1)
    assert np.isfinite(result.pixels[0]).all() and np.isnan(result.pixels[1]).all()
    record = json.loads((tmp_path / "det" / "target.json").read_text())
    assert record["points"] == [{"id": 0, "xyz_mm": [0.0, 0.0, 0.0]}] and record["kind"] == "circle"
    assert record["images"][0]["ellipse_px"]["semi_major"] == pytest.approx(50.0, abs=1.0)
    assert record["rejected"][0]["image"] == "image_0002.png"
    with pytest.raises(ParameterError, match="key 'diameter_mm' is missing"):
        parse_target_spec("circle:")


def test_the_detect_command_registers_without_numpy_and_writes_the_directory(image_set, tmp_path, capsys):
    """identification.images.command: what ``ta40-calib detect`` runs (hooked into the command line
    by ``register(sub)``); building its parser loads neither numpy nor OpenCV."""
    import argparse
    import subprocess
    import sys

    code = ("import argparse, sys; from identification.images import command; "
            "command.register(argparse.ArgumentParser().add_subparsers()); "
            "print('numpy' in sys.modules, 'cv2' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True).stdout.split() == ["False", "False"]
    from identification.images import command

    parser = argparse.ArgumentParser()
    command.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["detect", str(image_set[0] / "images.csv"), "--target", SPEC, "--out",
                              str(tmp_path / "det"), "--workers", "1"])
    assert args.run(args) == 0
    out = capsys.readouterr().out  # 3 x 24 corners and 12 of the board partly outside
    assert "5 images (960 x 600 px), 84 points found (24 per image), 1 image(s) skipped" in out
    assert (tmp_path / "det" / "pixels.csv").is_file() and (tmp_path / "det" / "target.json").is_file()
    with pytest.raises(SystemExit):
        parser.parse_args(["detect", "x.csv", "--target", SPEC, "--out", "d", "--workers", "0"])


def test_a_camera_file_of_blank_rows_only_is_refused(tmp_path):
    path = tmp_path / "px.csv"
    path.write_text("q1,q2,q3,q4,q5,q6,u1,v1,u2,v2\n0,0,0,0,0,0,,,,\n")
    with pytest.raises(DataFileError, match="no data row holds a pixel"):
        read_measurements(path, 6)


HD_CAMERA = CameraIntrinsics(np.array([[1400.0, 0.0, 960.0], [0.0, 1400.0, 600.0], [0.0, 0.0, 1.0]]),
                             np.array([-0.2, 0.08, 0.001, -0.0005, 0.0]), 1920, 1200)  # bench_images' camera


def test_an_image_target_is_searched_at_full_resolution_only_where_a_coarse_pass_puts_it(poster, monkeypatch):
    """SIFT runs on the image shrunk 4 times, then at full resolution in a window around the target
    only; the grid points keep the whole-image search's accuracy against the renderer's truth
    (bench_images measured 0.25 px RMS before and 0.26 px after on its realistic renders): each
    image's RMS under 0.35 px with every point found. Without a coarse homography the whole image
    is searched, as before (here 19 of the 20 points)."""
    from identification.images import sift

    target = parse_target_spec(f"image:{poster},width_mm=240")
    centre = np.r_[np.array(target.size_mm) / 2, 0.0]
    poses = [Registration(p.rotation, p.translation_mm * 1.3 + p.rotation @ -centre) for p in CLEAN_POSES]
    searched: list[tuple[int, ...]] = []
    matches = sift._matches
    monkeypatch.setattr(sift, "_matches", lambda t, grey: searched.append(grey.shape) or matches(t, grey))
    for i, pose in enumerate(poses):
        options = RenderOptions(blur_px=1.0, noise=3.0, light=0.4, seed=i)
        image = render_target(target, HD_CAMERA, pose, options)
        searched.clear()
        detection = detect_target(image.image, target)
        assert len(detection.ids) == 20 and rms(detection, image.corners_px) < 0.35
        assert searched[0] == (300, 480) and searched[1][0] * searched[1][1] < 0.25 * 1920 * 1200, searched
    monkeypatch.setattr(sift, "COARSE_SCALE", 64)  # a 30 x 19 px image: no homography
    searched.clear()
    detection = detect_target(image.image, target)
    assert searched[-1] == (1200, 1920)
    assert len(detection.ids) >= 19 and rms(detection, image.corners_px) < 0.35
