"""``import-bag --images``: a camera's images out of a bag, one per still window, with the
joints they were taken at and the camera_info, checked against the bag's known content."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from identification.bag_images import import_bag_images  # noqa: E402
from identification.bags import BagError  # noqa: E402
from identification.instruments import read_camera_info  # noqa: E402
from identification.kinematic_errors import ErrorModel  # noqa: E402
from identification.workflow import load_robot  # noqa: E402

POSES, HZ, MOVE_S, DWELL_S = 6, 25.0, 0.8, 1.6
K = [900.0, 0.0, 320.5, 0.0, 905.0, 240.5, 0.0, 0.0, 1.0]
D = [-0.1, 0.02, 0.001, -0.002, 0.0]


def _image(k: int, encoding: str) -> np.ndarray:
    """A distinct test picture per pose (BGR or grey, as OpenCV holds it)."""
    rng = np.random.default_rng(k)
    if encoding == "mono16":
        return rng.integers(0, 65535, (30, 40), dtype=np.uint16)
    if encoding == "mono8":
        return rng.integers(0, 255, (30, 40), dtype=np.uint8)
    return rng.integers(0, 255, (30, 40, 3), dtype=np.uint8)


def _write_bag(path: Path, poses: np.ndarray, names: list[str], encoding: str = "rgb8",
               infos: int = 1) -> Path:
    """Joint states at 25 Hz; three images per dwell (after the arm settles), one in each move."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    types = ts.types

    def header(t: float, frame: str = "camera") -> object:
        ns = int(round(t * 1e9))
        return types["std_msgs/msg/Header"](stamp=types["builtin_interfaces/msg/Time"](
            sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame)

    def image_msg(t: float, picture: np.ndarray) -> object:
        data = picture[:, :, ::-1] if encoding == "rgb8" else picture  # ROS rgb8: R first
        channels = 1 if data.ndim == 2 else data.shape[2]
        return types["sensor_msgs/msg/Image"](
            header=header(t), height=data.shape[0], width=data.shape[1], encoding=encoding, is_bigendian=0,
            step=data.shape[1] * channels * data.itemsize, data=np.frombuffer(data.tobytes(), np.uint8))

    def info_msg(t: float, fx: float) -> object:
        roi = types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                       do_rectify=False)
        return types["sensor_msgs/msg/CameraInfo"](
            header=header(t), height=30, width=40, distortion_model="plumb_bob", d=np.array(D),
            k=np.array([fx, *K[1:]]), r=np.eye(3).ravel(),
            p=np.array([fx, 0, 320.5, 0, 0, 905, 240.5, 0, 0, 0, 1, 0.0]),
            binning_x=0, binning_y=0, roi=roi)

    with Writer(path, version=9) as bag:
        joints = bag.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=ts)
        camera = bag.add_connection("/camera/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        info = bag.add_connection("/camera/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ts)
        previous, t0 = np.zeros_like(poses[0]), 10.0  # every pose is moved to
        for k, target in enumerate(poses):
            start = t0 + k * (MOVE_S + DWELL_S)
            for t in start + np.arange(0.0, MOVE_S + DWELL_S, 1.0 / HZ):
                s = min((t - start) / MOVE_S, 1.0)
                q = previous + (0.5 - 0.5 * np.cos(np.pi * s)) * (target - previous)
                msg = types["sensor_msgs/msg/JointState"](header=header(t, ""), name=names, position=q,
                                                          velocity=np.zeros(0), effort=np.zeros(0))
                bag.write(joints, int(t * 1e9), ts.serialize_cdr(msg, "sensor_msgs/msg/JointState"))
            shots = [start + 0.4] + [start + MOVE_S + 0.7 + 0.3 * i for i in range(3)]  # one while moving
            for i, t in enumerate(shots):
                picture = _image(100 * k + i, encoding)
                raw = ts.serialize_cdr(image_msg(t, picture), "sensor_msgs/msg/Image")
                bag.write(camera, int(t * 1e9), raw)
            for i in range(infos):
                fx = K[0] + (i if k == POSES - 1 else 0)  # infos > 1: the last pose's intrinsics change
                bag.write(info, int((start + 0.1 * i) * 1e9),
                          ts.serialize_cdr(info_msg(start, fx), "sensor_msgs/msg/CameraInfo"))
            previous = target
    return path


@pytest.fixture(scope="module")
def arm():
    robot = load_robot()
    em = ErrorModel(robot)
    poses = np.random.default_rng(3).uniform(0.5 * em.lower_rad, 0.5 * em.upper_rad, (POSES, em.n_joints))
    return robot, em, poses


@pytest.mark.parametrize("encoding", ["rgb8", "mono8", "mono16"])
def test_one_image_per_still_window_is_written_losslessly_with_its_joints_and_camera_info(tmp_path, arm,
                                                                                         encoding):
    import cv2

    robot, em, poses = arm
    bag = _write_bag(tmp_path / "run", poses, em.joint_names, encoding)
    result = import_bag_images(bag, "/joint_states", "/camera/image_raw", robot, tmp_path / "out",
                               camera_info_topic="/camera/camera_info")
    assert result.images == POSES and result.windows == POSES
    rows = (tmp_path / "out" / "images.csv").read_text().splitlines()
    assert rows[0] == "image," + ",".join(f"q{j + 1}" for j in range(em.n_joints)) and len(rows) == POSES + 1
    for k, row in enumerate(rows[1:]):
        name, *q = row.split(",")
        np.testing.assert_allclose(np.array(q, float), poses[k], atol=1e-12)
        written = cv2.imread(str(tmp_path / "out" / name), cv2.IMREAD_UNCHANGED)
        middle = 1 + 1  # the dwell's three shots: the middle one is nearest the window's middle
        np.testing.assert_array_equal(written, _image(100 * k + middle, encoding))
    camera = read_camera_info(tmp_path / "out" / "camera_info.yaml")
    np.testing.assert_allclose(camera.matrix.ravel(), K)
    np.testing.assert_allclose(camera.distortion, D)
    assert (camera.width, camera.height) == (40, 30)
    assert result.unused == {"outside the still windows or not the nearest the middle": 3 * POSES}


def test_each_image_message_is_deserialized_once(tmp_path, arm, monkeypatch):
    """One pass over the image topic: every image message is deserialized once (the stamps
    and the pixels of the one nearest each window's middle come from the same message)."""
    import contextlib

    import identification.bag_images as bag_images

    robot, em, poses = arm
    bag = _write_bag(tmp_path / "run", poses, em.joint_names)
    counts: dict[str, int] = {}
    opened = bag_images._open

    @contextlib.contextmanager
    def counting(path):
        with opened(path) as reader:
            deserialize = reader.deserialize

            def counted(raw, msgtype):
                counts[msgtype] = counts.get(msgtype, 0) + 1
                return deserialize(raw, msgtype)

            reader.deserialize = counted
            yield reader

    monkeypatch.setattr(bag_images, "_open", counting)
    result = import_bag_images(bag, "/joint_states", "/camera/image_raw", robot, tmp_path / "out")
    assert result.images == POSES
    assert counts["sensor_msgs/msg/Image"] == 4 * POSES  # the bag's images: four a pose


def test_a_camera_whose_intrinsics_change_and_an_unknown_encoding_are_refused(tmp_path, arm):
    robot, em, poses = arm
    bag = _write_bag(tmp_path / "run", poses, em.joint_names, infos=2)
    with pytest.raises(BagError, match="intrinsics change"):
        import_bag_images(bag, "/joint_states", "/camera/image_raw", robot, tmp_path / "out",
                          camera_info_topic="/camera/camera_info")
    assert not (tmp_path / "out").exists()
    bag = _write_bag(tmp_path / "run16", poses, em.joint_names, encoding="bayer_rggb8")
    with pytest.raises(BagError, match="bayer_rggb8"):
        import_bag_images(bag, "/joint_states", "/camera/image_raw", robot, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_the_command_line_writes_the_folder_that_detect_reads(tmp_path, arm):
    import subprocess
    import sys

    robot, em, poses = arm
    bag = _write_bag(tmp_path / "run", poses, em.joint_names)
    base = [sys.executable, "-m", "identification.cli", "import-bag", str(bag), "--joints", "/joint_states"]
    proc = subprocess.run([*base, "--images", "/camera/image_raw", "--out", str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert f"{POSES} images" in proc.stdout and (tmp_path / "out" / "images.csv").exists()
    both = subprocess.run([*base, "--images", "/camera/image_raw", "--measurement", "/x", "--out",
                           str(tmp_path / "o2")], capture_output=True, text=True, timeout=300)
    assert both.returncode == 2 and "one of --measurement" in both.stderr and not (tmp_path / "o2").exists()
