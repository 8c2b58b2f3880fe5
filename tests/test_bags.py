"""``import-bag``: bags written by rosbags' own writers, with known content from a simulated
TA-40 (a clock offset between topics, dropped messages, a pose where the arm never settles,
a renamed joint, /tf with two child frames), imported to a CSV that the reader reads and a
calibration fits to the simulated noise."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from identification.bags import (  # noqa: E402
    SPEED_BASELINE_S,
    BagFrameError,
    BagJointError,
    BagTopicError,
    NoWindowError,
    import_bag,
    still_windows,
)
from identification.cli.import_bag import register  # noqa: E402
from identification.data import read_measurements  # noqa: E402
from identification.kinematic_errors import ErrorModel  # noqa: E402
from identification.outputs import OutputExistsError, OutputLocationError  # noqa: E402
from identification.simulation import simulate  # noqa: E402
from identification.workflow import calibrate_measurements, load_robot  # noqa: E402

POSES = 40
NOISE_MM = 0.05
"""Per sample; a row is the mean of SAMPLES of them."""
SAMPLES = 7
OFFSET_S = 0.3
"""The tracker's clock runs this far ahead of the arm's."""
JOINT_HZ, MOVE_S, DWELL_S, REST_S, T0_S = 25.0, 0.8, 1.4, 1.0, 1000.0
RESTLESS = 5
"""The pose where the arm never settles (it oscillates, up to 0.02 rad/s, through its dwell)."""
SHORT = 7
"""The pose one of whose measurements is dropped."""
MARKER_XYZW = np.array([0.0, 0.0, np.sin(0.1), np.cos(0.1)])


@dataclass(frozen=True)
class Recording:
    """What the bag's topics carry, on the arm's clock (s), ROS units."""

    joints_t: np.ndarray
    joints_q: np.ndarray
    meas_t: np.ndarray
    meas_mm: np.ndarray
    meas_pose: np.ndarray
    """Pose index of each measurement (-1: after the joint states end)."""
    poses: np.ndarray


@pytest.fixture(scope="module")
def robot():
    return load_robot()


@pytest.fixture(scope="module")
def recording(robot) -> Recording:
    em = ErrorModel(robot)
    sim = simulate(em, n_poses=POSES, n_heldout=1, noise_mm=NOISE_MM, seed=3)
    poses = sim.calibration.q_rad
    home = 0.5 * (em.lower_rad + em.upper_rad)
    t = T0_S + np.arange(0.0, REST_S + POSES * (MOVE_S + DWELL_S), 1.0 / JOINT_HZ)
    q = np.tile(home, (len(t), 1))
    meas_t, meas_pose = [], []
    previous = home
    for k, target in enumerate(poses):
        start = T0_S + REST_S + k * (MOVE_S + DWELL_S)
        moving = (t >= start) & (t < start + MOVE_S)
        s = 0.5 - 0.5 * np.cos(np.pi * (t[moving] - start) / MOVE_S)
        q[moving] = previous + s[:, None] * (target - previous)
        dwell = t >= start + MOVE_S
        q[dwell] = target
        tau = t[dwell] - start - MOVE_S
        if k == RESTLESS:
            inside = tau < DWELL_S
            q[np.flatnonzero(dwell)[inside], 0] += (0.0016 * np.sin(np.pi * tau[inside] / DWELL_S)
                                                     * np.sin(2 * np.pi * 2.0 * tau[inside]))
        samples = start + MOVE_S + 0.6 + 0.1 * np.arange(SAMPLES)
        if k == SHORT:
            samples = np.delete(samples, 2)
        meas_t += list(samples)
        meas_pose += [k] * len(samples)
        previous = target
    meas_t.append(t[-1] + 1.0)  # after the joint states end: no joint state for it
    meas_pose.append(-1)
    meas_t_arr = np.array(meas_t)
    q_at = np.stack([np.interp(meas_t_arr, t, q[:, j]) for j in range(em.n_joints)], axis=1)
    exact = sim.instrument.apply(em.positions_mm(sim.true_x, q_at))
    noisy = exact + np.random.default_rng(7).normal(0.0, NOISE_MM, exact.shape)
    keep = np.ones(len(t), bool)
    dropped = T0_S + REST_S + 3 * (MOVE_S + DWELL_S) + MOVE_S + 0.7  # a joint state lost in pose 3's dwell
    keep[np.searchsorted(t, dropped)] = False
    return Recording(t[keep], q[keep], meas_t_arr, noisy, np.array(meas_pose), poses)


def _messages(ts, ros1: bool, rec: Recording, names: list[str], published: list[str],
              stamped: bool = True) -> dict[str, tuple[str, list]]:
    """Topic -> (type, [(receive ns, message)]): joints (``names`` are the chain's, ``published``
    the message's, in its order; a name not in the chain at 0.04), a point topic and /tf with two
    child frames."""
    types = ts.types

    def header(t_s: float, frame: str = "tracker") -> object:
        ns = int(round(t_s * 1e9))
        stamp = types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        extra = {"seq": 0} if ros1 else {}
        return types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame, **extra)

    def ns(t_s: float) -> int:
        return int(round(t_s * 1e9))

    empty = np.zeros(0)
    joints = []
    for t, q in zip(rec.joints_t, rec.joints_q):
        values = dict(zip(names, q))
        joints.append((ns(t + 0.002), types["sensor_msgs/msg/JointState"](
            header=header(t, ""), name=published, position=np.array([values.get(n, 0.04) for n in published]),
            velocity=empty, effort=empty)))
    vec, quat = types["geometry_msgs/msg/Vector3"], types["geometry_msgs/msg/Quaternion"]
    points, tf = [], []
    for t, p in zip(rec.meas_t, rec.meas_mm / 1000.0):
        tracker = header(t + OFFSET_S if stamped else 0.0)
        points.append((ns(t + 0.004), types["geometry_msgs/msg/PointStamped"](
            header=tracker, point=types["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]))))
        transforms = [types["geometry_msgs/msg/TransformStamped"](
            header=tracker, child_frame_id=child, transform=types["geometry_msgs/msg/Transform"](
                translation=vec(x=xyz[0], y=xyz[1], z=xyz[2]), rotation=quat(*MARKER_XYZW)))
            for child, xyz in (("tool_marker", p), ("base_marker", (0.1, 0.2, 0.3)))]
        tf.append((ns(t + 0.004), types["tf2_msgs/msg/TFMessage"](transforms=transforms)))
    return {"/joint_states": ("sensor_msgs/msg/JointState", joints),
            "/tracker/point": ("geometry_msgs/msg/PointStamped", points),
            "/tf": ("tf2_msgs/msg/TFMessage", tf)}


def write_bag(path: Path, rec: Recording, names: list[str], storage: str = "sqlite3",
              published: list[str] | None = None, stamped: bool = True) -> Path:
    """A bag of ``rec``: ROS 2 (``sqlite3``, ``mcap``) or ROS 1 (``ros1``), by rosbags' writers;
    the joint states name ``published`` (default ``names``, the chain's); not ``stamped``: the
    tracker's header stamps are left unset (zero)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ros1 = storage == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if ros1:  # noetic's store lacks tf2_msgs; the bag carries the definition it is written with
        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                       "tf2_msgs/msg/TFMessage"))
    topics = _messages(ts, ros1, rec, names, published or names, stamped)
    if ros1:
        from rosbags.rosbag1 import Writer as Writer1

        writer: object = Writer1(path)
        serialize = ts.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        writer = Writer(path, version=9, storage_plugin=plugin)
        serialize = ts.serialize_cdr
    with writer as w:  # type: ignore[attr-defined]
        for topic, (msgtype, messages) in topics.items():
            connection = w.add_connection(topic, msgtype, typestore=ts)
            for received_ns, msg in messages:
                w.write(connection, received_ns, serialize(msg, msgtype))
    return path


def _scatter(path: Path) -> np.ndarray:
    """The (samples, std x, y, z) comment lines of an imported CSV."""
    rows = [line[2:].split(",") for line in path.read_text().splitlines()
            if line.startswith("# ") and line[2:3].isdigit()]
    return np.array(rows, float)[:, 1:]


@pytest.fixture(scope="module")
def ros2_bag(tmp_path_factory, recording, robot) -> Path:
    return write_bag(tmp_path_factory.mktemp("bags") / "run", recording, ErrorModel(robot).joint_names)


@pytest.fixture(scope="module")
def imported(tmp_path_factory, ros2_bag, robot):
    out = tmp_path_factory.mktemp("csv") / "data.csv"
    return import_bag(ros2_bag, "/joint_states", "/tracker/point", robot, out)


def test_a_ros2_bag_imports_to_a_csv_of_the_still_windows_in_mm_and_chain_order(imported, recording, robot):
    data = read_measurements(imported.out, ErrorModel(robot).n_joints)
    kept = [k for k in range(POSES) if k != RESTLESS]
    assert len(data) == imported.rows == len(kept)
    np.testing.assert_allclose(data.q_rad, recording.poses[kept], atol=1e-12)
    means = np.array([recording.meas_mm[recording.meas_pose == k].mean(axis=0) for k in kept])
    np.testing.assert_allclose(data.positions_mm, means, atol=1e-9)
    counts = [SAMPLES - (k == SHORT) for k in kept]
    assert list(imported.samples) == counts
    stds = np.array([recording.meas_mm[recording.meas_pose == k].std(axis=0, ddof=1) for k in kept])
    scatter = _scatter(imported.out)
    np.testing.assert_array_equal(scatter[:, 0], counts)
    np.testing.assert_allclose(scatter[:, 1:], stds, rtol=1e-5)
    np.testing.assert_allclose(imported.scatter_mm, stds, rtol=1e-9)
    np.testing.assert_allclose(data.sigma, stds / np.sqrt(counts)[:, None], rtol=1e-5)  # standard errors


def test_the_report_counts_every_dropped_window_and_unused_message(imported):
    assert imported.windows_dropped == {"never settled": 1, "no measurement in it": 1, "joints missing": 1}
    unused = imported.unused
    assert unused["/tracker/point", "arm moving"] + unused.get(("/tracker/point", "arm not yet settled"), 0) \
        == SAMPLES
    assert unused["/tracker/point", "no joint state at its stamp"] == 1
    assert unused["/tf", "not asked for"] == POSES * SAMPLES  # one short, one after the joints
    assert imported.topics == {"/joint_states": "sensor_msgs/JointState", "/tf": "tf2_msgs/TFMessage",
                               "/tracker/point": "geometry_msgs/PointStamped"}
    assert any("never settled" in line for line in imported.summary())


def test_the_clock_offset_is_estimated_from_stamps_against_receive_times_or_given(imported, ros2_bag,
                                                                                  robot, tmp_path):
    # header minus receive: +0.3 - 0.004 s on the tracker, -0.002 s on the arm
    assert imported.estimated_offset_s == pytest.approx(OFFSET_S - 0.002, abs=1e-6)
    assert not imported.offset_given
    given = import_bag(ros2_bag, "/joint_states", "/tracker/point", robot, tmp_path / "d.csv",
                       clock_offset_s=OFFSET_S)
    assert given.offset_given and given.clock_offset_s == OFFSET_S
    np.testing.assert_allclose(read_measurements(given.out).positions_mm,
                               read_measurements(imported.out).positions_mm, atol=1e-12)


def test_a_calibration_from_the_imported_csv_reaches_the_simulated_noise(imported, robot):
    data = read_measurements(imported.out, ErrorModel(robot).n_joints)
    calibration = calibrate_measurements(robot, data, model="geometric")
    expected = NOISE_MM / np.sqrt(SAMPLES)  # the noise of a mean of SAMPLES samples
    assert 0.6 * expected < calibration.result.sigma_mm < 1.5 * expected


@pytest.mark.parametrize("storage", ["ros1", "mcap"])
def test_a_ros1_bag_and_an_mcap_bag_import_as_the_sqlite3_bag_does(storage, recording, robot, imported,
                                                                   tmp_path):
    bag = write_bag(tmp_path / ("run.bag" if storage == "ros1" else "run"), recording,
                    ErrorModel(robot).joint_names, storage)
    other = import_bag(bag, "/joint_states", "/tracker/point", robot, tmp_path / "data.csv")
    np.testing.assert_array_equal(read_measurements(other.out).positions_mm,
                                  read_measurements(imported.out).positions_mm)
    assert other.windows_dropped == imported.windows_dropped and other.unused == imported.unused


def test_tf_with_two_child_frames_picks_one_and_counts_the_other(ros2_bag, robot, recording, imported,
                                                                 tmp_path):
    with pytest.raises(BagFrameError, match="base_marker, tool_marker"):
        import_bag(ros2_bag, "/joint_states", "/tf", robot, tmp_path / "tf.csv")
    with pytest.raises(BagFrameError, match="no transform to child frame 'flange'"):
        import_bag(ros2_bag, "/joint_states", "/tf", robot, tmp_path / "tf.csv", child_frame="flange")
    tf = import_bag(ros2_bag, "/joint_states", "/tf", robot, tmp_path / "tf.csv", child_frame="tool_marker")
    data = read_measurements(tf.out)
    assert tf.kind == data.measurement_kind == "pose"
    np.testing.assert_allclose(data.positions_mm, read_measurements(imported.out).positions_mm, atol=1e-9)
    np.testing.assert_allclose(data.orientations_xyzw, np.tile(MARKER_XYZW, (len(data), 1)), atol=1e-12)
    assert tf.unused["/tf", "child frame base_marker, not tool_marker"] == len(recording.meas_t)
    points = import_bag(ros2_bag, "/joint_states", "/tf", robot, tmp_path / "p.csv",
                        child_frame="tool_marker", position_only=True)
    assert read_measurements(points.out).measurement_kind == "point"


def _first_pose(recording: Recording) -> Recording:
    """The rest and the first pose of ``recording``, with its measurements."""
    return Recording(recording.joints_t[:100], recording.joints_q[:100], recording.meas_t[:SAMPLES],
                     recording.meas_mm[:SAMPLES], recording.meas_pose[:SAMPLES], recording.poses)


def test_joints_are_matched_by_name_whatever_their_order_and_other_joints_in_the_message(
        recording, robot, tmp_path):
    names = ErrorModel(robot).joint_names
    published = ["gripper_finger_joint", *names[::-1]]
    bag = write_bag(tmp_path / "shuffled", _first_pose(recording), names, published=published)
    result = import_bag(bag, "/joint_states", "/tracker/point", robot, tmp_path / "data.csv")
    data = read_measurements(result.out, len(names))
    np.testing.assert_allclose(data.q_rad, recording.poses[:1], atol=1e-12)
    np.testing.assert_allclose(data.positions_mm, recording.meas_mm[:SAMPLES].mean(axis=0, keepdims=True),
                               atol=1e-9)


def test_a_renamed_joint_is_refused_naming_the_names_found(recording, robot, tmp_path):
    names = ErrorModel(robot).joint_names
    renamed = [*names[:2], "elbow", *names[3:]]
    bag = write_bag(tmp_path / "renamed", _first_pose(recording), renamed)
    with pytest.raises(BagJointError, match=r"joint\(s\) joint3; it names elbow, joint1, joint2") as err:
        import_bag(bag, "/joint_states", "/tracker/point", robot, tmp_path / "data.csv")
    assert str(bag) in str(err.value) and "\n" not in str(err.value)


def test_a_missing_topic_is_refused_listing_the_topics_the_bag_holds(ros2_bag, robot, tmp_path):
    with pytest.raises(BagTopicError, match=r"/tracker/pose is not in the bag; the bag holds "
                                            r"/joint_states \(sensor_msgs/JointState\), /tf"):
        import_bag(ros2_bag, "/joint_states", "/tracker/pose", robot, tmp_path / "data.csv")
    with pytest.raises(BagTopicError, match="is a sensor_msgs/JointState, not a geometry_msgs/PointStamped"):
        import_bag(ros2_bag, "/joint_states", "/joint_states", robot, tmp_path / "data.csv")
    assert not (tmp_path / "data.csv").exists()


def test_still_windows_start_a_settling_time_after_the_arm_stops():
    t = np.arange(0.0, 3.0, 0.01)
    q = np.where(t < 1.0, t, 1.0)[:, None]  # moves at 1 rad/s, then stands
    windows = still_windows(t, q, 0.002, 0.5)
    assert len(windows.spans) == 1  # still once the speed baseline holds no motion, settled 0.5 s later
    assert windows.spans[0] == pytest.approx((1.0 + SPEED_BASELINE_S + 0.5, t[-1]), abs=0.011)
    assert still_windows(t, q, 0.002, 2.5).short_stops == 1


def test_the_command_imports_a_bag_and_prints_what_it_left_out(ros2_bag, tmp_path, capsys):
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    out = tmp_path / "data.csv"
    args = parser.parse_args(["import-bag", str(ros2_bag), "--joints", "/joint_states",
                              "--measurement", "/tf", "--child-frame", "tool_marker", "--out", str(out),
                              "--settle-s", "0.4"])
    assert args.run(args) == 0
    printed = capsys.readouterr().out
    assert f"wrote {out}: {POSES - 1} pose rows" in printed
    assert "not used: 280 on /tracker/point (not asked for)" in printed
    assert "windows dropped: 1 joints missing, 1 never settled, 1 no measurement in it" in printed


def test_a_bag_with_no_settled_measurement_is_refused_saying_why_the_measurements_were_left_out(
        ros2_bag, robot, tmp_path):
    with pytest.raises(NoWindowError, match=r"0 still windows; measurements left out: .*arm not yet settled"):
        import_bag(ros2_bag, "/joint_states", "/tracker/point", robot, tmp_path / "data.csv", settle_s=100.0)
    assert not (tmp_path / "data.csv").exists()


def test_the_output_follows_the_one_output_policy(ros2_bag, robot, tmp_path):
    (tmp_path / "data.csv").write_text("mine")
    with pytest.raises(OutputExistsError):
        import_bag(ros2_bag, "/joint_states", "/tracker/point", robot, tmp_path / "data.csv")
    with pytest.raises(OutputLocationError, match="an input of this command"):
        import_bag(ros2_bag, "/joint_states", "/tracker/point", robot, ros2_bag / "data.csv")
    assert (tmp_path / "data.csv").read_text() == "mine"


def test_unset_header_stamps_fall_back_to_receive_times_and_are_counted(recording, robot, tmp_path):
    names = ErrorModel(robot).joint_names
    bag = write_bag(tmp_path / "unstamped", _first_pose(recording), names, stamped=False)
    result = import_bag(bag, "/joint_states", "/tracker/point", robot, tmp_path / "data.csv")
    assert result.unstamped == {"/tracker/point": SAMPLES}
    assert result.estimated_offset_s == pytest.approx(0.002, abs=1e-6)  # receive 4 ms late, joints 2 ms
    assert result.samples == (SAMPLES,)
    assert f"header stamp unset on {SAMPLES} messages of /tracker/point" in "\n".join(result.summary())


def test_encoder_jitter_at_a_high_rate_is_not_motion():
    t = np.arange(0.0, 2.0, 0.002)  # 500 Hz, a count of 1e-5 rad flickering: 0.005 rad/s sample to sample
    q = (1e-5 * (np.arange(len(t)) % 2))[:, None]
    windows = still_windows(t, q, 0.002, 0.5)
    assert len(windows.spans) == 1 and windows.spans[0] == pytest.approx((0.5, t[-1]), abs=0.11)


def test_the_command_line_spells_the_bag_defaults_as_the_library_has_them():
    """--help names them without importing numpy: the two agree."""
    from identification import bags
    from identification.cli import import_bag

    assert (import_bag.DEFAULT_STILL_RAD_S, import_bag.DEFAULT_SETTLE_S) == (bags.DEFAULT_STILL_RAD_S,
                                                                             bags.DEFAULT_SETTLE_S)
