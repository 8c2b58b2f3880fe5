"""Redundant parameters: structure rules against the numerical rank, on several arms."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from identification.kinematic_errors import ErrorModel
from identification.redundancy import (
    analytical_elimination,
    column_scales,
    numerical_elimination,
    stacked_jacobian,
)
from ta40_pin import ta40_from_dh
from ta40_pin.robots import load_robot_by_name

OFF_AXIS = pin.SE3(np.eye(3), np.array([0.06, -0.04, 0.05]))  # a target 72 mm off the axis


def _arms():
    ur5, panda = load_robot_by_name("ur5"), load_robot_by_name("panda")
    return {
        "ta40": (load_robot_by_name("ta40"), True),
        "ta40 off-axis target": (ta40_from_dh(tool_offset=OFF_AXIS), False),
        "ur5": (ur5, True),
        "ur5 off-axis target": (ur5.with_tool("ee_link", OFF_AXIS, "target"), False),
        "panda": (panda, True),
        "panda off-axis target": (panda.with_tool("panda_hand", OFF_AXIS, "target"), False),
    }


ARMS = _arms()


@pytest.fixture(scope="module", params=list(ARMS))
def arm(request):
    robot, on_axis = ARMS[request.param]
    return ErrorModel(robot), on_axis


def _rank(jac):
    s = np.linalg.svd(jac / column_scales(jac), compute_uv=False)
    return int((s > 1e-8 * s[0]).sum())


@pytest.mark.parametrize("measurement", ["position", "pose"])
def test_rules_and_numerical_rank_agree(arm, measurement):
    em, _ = arm
    rules = analytical_elimination(em, measurement)
    numeric = numerical_elimination(em, measurement, n_poses=150, seed=1)
    jac = stacked_jacobian(em, measurement, n_poses=150, seed=2)
    assert rules.count == numeric.count == _rank(jac)
    assert _rank(jac[:, list(rules.indices)]) == rules.count  # kept columns independent


@pytest.mark.parametrize("measurement", ["position", "pose"])
def test_counts_follow_the_classical_formulas(arm, measurement):
    """4R + 2P + 6 for full pose; 4R + 2P + 3 for a point, 2 fewer on the last axis."""
    em, on_axis = arm
    n_rev = em.joint_types.count("revolute")
    n_pri = em.joint_types.count("prismatic")
    expected = 4 * n_rev + 2 * n_pri + (6 if measurement == "pose" else 3)
    if measurement == "position" and on_axis:
        expected -= 2
    assert analytical_elimination(em, measurement).count == expected


@pytest.mark.parametrize("measurement", ["position", "pose"])
def test_reduced_model_predicts_what_the_full_model_predicts(arm, measurement):
    """Any full error vector's first-order effect is reproduced by the kept parameters."""
    em, _ = arm
    rules = analytical_elimination(em, measurement)
    jac = stacked_jacobian(em, measurement, n_poses=80, seed=3)
    rng = np.random.default_rng(0)
    scale = np.tile(np.r_[np.ones(3), np.full(3, 1e-3)], em.n_frames)
    for _ in range(3):
        full = jac @ (rng.normal(size=em.n_parameters) * scale)
        kept = jac[:, list(rules.indices)]
        coeffs, *_ = np.linalg.lstsq(kept, full, rcond=None)
        assert np.abs(kept @ coeffs - full).max() < 1e-9


def test_each_elimination_names_its_rule_and_where_it_goes():
    em = ErrorModel(load_robot_by_name("ta40"))
    rules = {e.parameter: e for e in analytical_elimination(em, "position").eliminated}
    # z0 = y1 for the TA-40 (alpha1 = +90 deg): frame 0's z shift is frame 1's y shift.
    assert dict(rules["frame0.trans_z"].absorbed_by) == pytest.approx({"frame1.trans_y": 1.0})
    assert "revolute joint 'joint1'" in rules["frame0.rot_z"].rule
    assert "does not move the measured point" in rules["frame6.rot_x"].rule
    # The tool is d6 = 360 mm along z5: tilting frame 5 is a 360 mm lever.
    assert dict(rules["frame5.rot_y"].absorbed_by) == pytest.approx({"frame5.trans_x": 360.0})


def test_on_axis_tolerance_decides_whether_a_short_lever_counts():
    """The real UR5 target is 0.09 mm off the flange axis: on it at 1 mm, off it at 1 um."""
    from ta40_pin import Robot

    from .conftest import UR5_DATA

    em = ErrorModel(Robot.from_urdf(UR5_DATA / "robot.urdf"))
    assert analytical_elimination(em, "position", axis_tolerance_mm=1.0).count == 25
    assert analytical_elimination(em, "position", axis_tolerance_mm=1e-3).count == 27


def _every_link_as_tool():
    from ta40_pin.robots import EXAMPLE_ROBOTS, example_robots_dir

    yield "ta40", None, [f"frame{i}" for i in range(1, 7)] + ["tool"]
    for name in ("ur5", "panda"):
        robot = load_robot_by_name(name)
        links = [f.name for f in robot.model.frames  # the Panda's right finger sits on a mimic
                 if f.type == pin.FrameType.BODY and f.parentJoint > 0  # joint: refused since
                 and f.name != "panda_rightfinger"]  # issue 9 (test_bad_input)
        yield name, example_robots_dir() / EXAMPLE_ROBOTS[name][0], links


@pytest.mark.parametrize("name, urdf, links", list(_every_link_as_tool()), ids=["ta40", "ur5", "panda"])
def test_rules_and_rank_agree_for_every_link_as_the_tool(name, urdf, links):
    """Including the wrist centre (TA-40 frame5, on the axes of joints 4 and 5) and flange
    frames on the last axis: the on-axis rule repeats down the chain."""
    from identification.workflow import load_robot

    for link in links:
        em = ErrorModel(load_robot(urdf, link))
        for measurement in ("position", "pose"):
            rules = analytical_elimination(em, measurement).count
            rank = numerical_elimination(em, measurement).count
            assert rules == rank, (name, link, measurement, rules, rank)


def test_the_chain_rules_and_the_reach_are_computed_once_per_robot_and_unchanged_by_a_call():
    """Each calibration builds its error models anew (a rehearsal, 100 times): the chain's
    rules and the reach are kept per robot, the same as computed afresh, and a call that
    adds the measurement's rules does not add them to the kept ones."""
    import identification.kinematic_errors as error_model
    import identification.redundancy as redundancy

    robot = ta40_from_dh()
    first = analytical_elimination(ErrorModel(robot), "point", 1.0)
    kept = dict(redundancy._CHAIN_ELIMINATIONS[robot])
    again = analytical_elimination(ErrorModel(robot), "pose", 1.0)
    assert redundancy._CHAIN_ELIMINATIONS[robot] == kept  # the pose's rules were not added to it
    assert analytical_elimination(ErrorModel(robot), "point", 1.0) == first
    redundancy._CHAIN_ELIMINATIONS.pop(robot)
    assert analytical_elimination(ErrorModel(robot), "point", 1.0) == first
    assert again == analytical_elimination(ErrorModel(robot), "pose", 1.0)
    reach = ErrorModel(robot).reach_mm
    error_model._REACH_MM.pop(robot)
    assert ErrorModel(robot).reach_mm == reach
