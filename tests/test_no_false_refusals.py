"""The guard after the fit refuses a wrong unit, robot or tool frame, not a weakly
determined combination (issue 18, part 4): twins of the two real cases it refused.

* A fixed camera seeing a TA-40 whose target is on the tool point (on the last joint's
  axis), 100 poses at 0.3 px: the fit put frame5's tilts at 9-13 deg with standard
  deviations of 10-12 deg.
* A 7R cable-driven arm (a Panda) measured by a tracker at commanded angles on a grid of
  216 poses, 2 mm repeatability, its tool point 3 mm off the last axis: the on-axis rule's
  tilts come back and the fit put frame6.rot_y at 12.8 deg (std 4.9 deg).

And a third found on the way: a camera whose target is off the tool point, whose frame 0
errors take up solvePnP's start (100 mm and more).

The first two calibrated with ``force`` reproduce the refusal's estimate (checked here, so a twin that
stops reproducing it fails); by default the tilts are kept at nominal, and the held-out error
is no worse than ``force``'s.
"""

from __future__ import annotations

import numpy as np
import pytest

from identification.checks import ImplausibleEstimateError
from identification.cli import main
from identification.data import MeasurementSet, write_measurements
from identification.instruments import CameraIntrinsics, CameraMeasurement
from identification.kinematic_errors import ErrorModel
from identification.metrics import rms
from identification.simulation import grid_configurations, simulate, simulate_camera, simulate_commanded
from identification.workflow import calibrate_measurements, load_robot
from ta40_pin.robots import EXAMPLE_ROBOTS, example_robots_dir, load_robot_by_name

FIVE_DEG = np.radians(5.0)
COMMANDED_SEED = 6
"""The seed of :func:`simulate_commanded` whose fit main refused (frame6.rot_y at 12.8 deg)."""


def _panda():
    robot = load_robot_by_name("panda")
    return load_robot(robot.urdf, robot.tool_frame)


def _camera_pixel_rms(calibration, experiment) -> float:
    """Held-out RMS pixel distance against the noise-free pixels, px."""
    d = calibration.result.predict_observations(experiment.heldout) - experiment.heldout_true
    return float(np.sqrt(np.nanmean(np.sum(d.reshape(len(d), -1, 2) ** 2, axis=2))))


@pytest.mark.parametrize("seed", [0, 2])
def test_a_camera_seeing_a_target_on_the_last_axis_calibrates_with_its_tilts_at_nominal(seed):
    robot = load_robot()
    intrinsics = CameraIntrinsics.ideal()
    camera = CameraMeasurement(intrinsics, 1, 0.3)
    twin = simulate_camera(ErrorModel(robot), [[0.0, 0.0, 0.0]], intrinsics, 100, 200, pixel_noise_px=0.3,
                           seed=seed)
    forced = calibrate_measurements(robot, twin.calibration, measurement=camera, force=True)
    tilts = {name: forced.result.estimates[name] for name in ("frame5.rot_x", "frame5.rot_y")}
    beyond = [name for name, (value, _) in tilts.items() if abs(value) > FIVE_DEG]
    assert beyond, tilts  # the twin reproduces the refused estimate
    assert all(abs(value) < FIVE_DEG + 3 * std for value, std in tilts.values())  # weakly determined
    for model in ("geometric", "auto"):
        default = calibrate_measurements(robot, twin.calibration, measurement=camera, model=model)
        assert set(beyond) <= set(default.fixed), default.fixed
        assert {u.cause for u in default.undetermined} == {"weak"}
        assert any("kept at nominal, beyond a real arm's errors" in w and beyond[0] in w
                   for w in default.warnings)
        assert _camera_pixel_rms(default, twin) <= _camera_pixel_rms(forced, twin) * 1.01


@pytest.mark.parametrize("seed", [0, 3])
def test_a_camera_6_m_away_calibrates_with_frame_0_taking_up_its_start(seed):
    """A target 80 mm off the tool point: solvePnP's start (at the design offset, 0) is
    100 mm off, frame 0's errors take it up (103-107 mm, std 1.3 mm; main refused them),
    and nothing else is beyond a real arm's errors: the calibration is force's."""
    robot = load_robot()
    intrinsics = CameraIntrinsics.ideal()
    camera = CameraMeasurement(intrinsics, 1, 0.3)
    twin = simulate_camera(ErrorModel(robot), [[80.0, 0.0, 40.0]], intrinsics, 100, 1, pixel_noise_px=0.3,
                           seed=seed, distance_m=6.0)
    default, forced = (calibrate_measurements(robot, twin.calibration, measurement=camera, force=f)
                       for f in (False, True))
    frame0 = [abs(v) for name, (v, _) in forced.result.estimates.items() if name.startswith("frame0.trans")]
    assert max(frame0) > 0.05 * ErrorModel(robot).reach_mm  # the twin is the case refused
    np.testing.assert_array_equal(default.result.x, forced.result.x)
    assert default.fixed == ()


def test_a_7r_arm_at_commanded_angles_calibrates_with_its_last_tilts_at_nominal():
    robot = _panda()
    twin = simulate_commanded(ErrorModel(robot), grid_configurations(ErrorModel(robot)), seed=COMMANDED_SEED)
    forced = calibrate_measurements(robot, twin.calibration, model="geometric", force=True)
    assert any("the data see the tilts" in w for w in forced.warnings)  # the on-axis rule restored them
    value, std = forced.result.estimates["frame6.rot_y"]
    assert abs(value) > FIVE_DEG and abs(value) < FIVE_DEG + 3 * std, (value, std)
    default = calibrate_measurements(robot, twin.calibration, model="geometric")
    assert "frame6.rot_y" in default.fixed
    for truth in (twin.heldout.positions_mm, twin.heldout_true_mm):  # measured; at the commanded angles
        heldout = [rms(c.result.predict_observations(twin.heldout) - truth) for c in (default, forced)]
        assert heldout[0] <= heldout[1] * 1.01, heldout


def test_the_7r_twin_calibrates_by_default_through_the_command_line(tmp_path):
    robot = _panda()
    twin = simulate_commanded(ErrorModel(robot), grid_configurations(ErrorModel(robot)), seed=COMMANDED_SEED)
    write_measurements(tmp_path / "grid.csv", twin.calibration)
    urdf, tool = EXAMPLE_ROBOTS["panda"]
    for model in ("geometric", "auto"):
        code = main(["calibrate", str(tmp_path / "grid.csv"), "--urdf", str(example_robots_dir() / urdf),
                     "--tool-frame", tool, "--model", model, "--out", str(tmp_path / model)])
        assert code == 0, model


def test_the_grid_puts_every_joint_at_every_level_equally_often():
    em = ErrorModel(_panda())
    q = grid_configurations(em, levels=6)
    assert q.shape == (216, em.n_joints)
    for j in range(em.n_joints):
        _, counts = np.unique(q[:, j], return_counts=True)
        assert len(counts) == 6 and (counts == 36).all(), j
    assert len(np.unique(q, axis=0)) == 216


def test_a_well_determined_calibration_is_the_same_with_or_without_force():
    """Nothing beyond a real arm's errors: the guard changes nothing (no parameter moved)."""
    robot = load_robot()
    data = simulate(ErrorModel(robot), n_poses=60, n_heldout=1, seed=3).calibration
    default, forced = (calibrate_measurements(robot, data, force=f) for f in (False, True))
    np.testing.assert_array_equal(default.result.x, forced.result.x)
    assert default.fixed == forced.fixed


def test_a_wrong_tool_frame_is_still_refused_after_the_fit_and_named():
    """A tool point 150 mm to the side of the URDF's (a wrong --tool-frame): the checks before
    the fit let it through (the rigid registration absorbs part of it), the fit finds it to a
    fraction of a millimetre and refuses it: the data determine it."""
    robot = load_robot()
    em = ErrorModel(robot)
    ex = simulate(em, n_poses=60, n_heldout=1, seed=3)
    x = ex.true_x.copy()
    x[em.names.index("frame6.trans_y")] += 150.0
    data = MeasurementSet(ex.calibration.q_rad, ex.instrument.apply(em.positions_mm(x, ex.calibration.q_rad)),
                          "side_tool.csv")
    refusal = r"^side_tool.csv: the fit puts frame6.trans_y at 15\d mm, beyond"
    for model in ("geometric", "auto"):
        with pytest.raises(ImplausibleEstimateError, match=refusal):
            calibrate_measurements(robot, data, model=model)
