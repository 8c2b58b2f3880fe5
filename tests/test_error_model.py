"""The generalized error model on any serial URDF: predictions and Jacobians."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from identification.data import read_measurements
from identification.kinematic_errors import ErrorModel
from identification.linalg import POSE_BLOCK
from identification.record import CalibrationRecord
from identification.simulation import random_errors
from identification.workflow import calibrate_measurements, load_robot
from ta40_pin import (
    TA40_DH,
    CalibrationError,
    Robot,
    appendix_a,
    frame_placements,
    ta40_from_dh,
    tool_positions_m,
)
from ta40_pin.generalized_errors import ERROR_NAMES
from ta40_pin.robots import load_robot_by_name
from ta40_pin.verify import column_map

from .conftest import UR5_DATA

ROBOTS = ["ta40", "ur5", "panda"]


@pytest.fixture(scope="module", params=ROBOTS)
def em(request):
    return ErrorModel(load_robot_by_name(request.param))


def _errors(em, seed=0, scale=1.0):
    return random_errors(em, np.random.default_rng(seed), 1.0 * scale, 0.2 * scale)


def _full_q(em, q_chain):
    """Chain configurations placed into the full model's configuration vector."""
    q = np.tile(pin.neutral(em.robot.model), (len(q_chain), 1))
    q[:, em.q_indices] = q_chain
    return q


def test_ta40_augmented_model_equals_the_dh_urdf_with_the_same_errors(ta40):
    """Two formulations: free-flyer joints in Pinocchio vs errors written into the URDF."""
    em = ErrorModel(ta40)
    x = _errors(em, seed=3, scale=3.0)
    q = em.random_configurations(300, seed=1)
    exact = tool_positions_m(ta40_from_dh(TA40_DH, x.reshape(7, 6)), q) * 1e3
    assert np.abs(em.positions_mm(x, q) - exact).max() < 1e-9
    assert np.abs(em.evaluate(x, q)[0] - exact).max() < 1e-9


def test_perturbed_plain_model_equals_the_augmented_model(em):
    x = _errors(em, seed=4)
    q = em.random_configurations(100, seed=2)
    robot = Robot(em.perturbed_model(x), em.robot.tool_frame)
    plain = tool_positions_m(robot, _full_q(em, q)) * 1e3
    assert np.abs(em.positions_mm(x, q) - plain).max() < 1e-9


def test_perturbed_model_is_a_new_value(em):
    q = em.random_configurations(5, seed=9)
    before = em.positions_mm(np.zeros(em.n_parameters), q)
    em.perturbed_model(_errors(em, seed=5))
    np.testing.assert_array_equal(em.positions_mm(np.zeros(em.n_parameters), q), before)
    nominal = tool_positions_m(em.robot, _full_q(em, q)) * 1e3
    assert np.abs(before - nominal).max() < 1e-9


@pytest.mark.parametrize("rows", [3, 6])
def test_jacobian_equals_central_differences_at_nonzero_errors(em, rows):
    x = _errors(em, seed=6, scale=5.0)
    q = em.random_configurations(6, seed=3)
    jac = em.jacobian(x, q, rows=rows)
    step = 1e-5
    for j in range(em.n_parameters):
        dx = np.zeros(em.n_parameters)
        dx[j] = step
        plus, minus = em.placements(x + dx, q), em.placements(x - dx, q)
        lin = (plus[:, :3, 3] - minus[:, :3, 3]) / (2 * step)
        np.testing.assert_allclose(jac[:, :3, j], lin, atol=2e-6, err_msg=em.names[j])
        if rows == 6:
            ang = np.array([pin.log3(p[:3, :3] @ m[:3, :3].T) for p, m in zip(plus, minus)])
            np.testing.assert_allclose(jac[:, 3:, j], ang / (2 * step), atol=1e-8, err_msg=em.names[j])


def test_rotation_about_z_of_an_error_frame_is_the_next_joints_own_motion(em):
    """Error frames have z on the joint axis: frame k's rot_z column is joint k+1's column."""
    q = em.random_configurations(20, seed=4)
    jac = em.jacobian(np.zeros(em.n_parameters), q, rows=6)
    model, data = em.robot.model, em.robot.model.createData()
    for i, qi in enumerate(_full_q(em, q)):
        joint_jac = pin.computeFrameJacobian(model, data, qi, em.robot.tool_frame_id,
                                             pin.LOCAL_WORLD_ALIGNED)
        for k in range(em.n_joints):
            if em.joint_types[k] != "revolute":
                continue
            column = joint_jac[:, em.q_indices[k]]
            rot_z = jac[i, :, 6 * k + 5]
            np.testing.assert_allclose(rot_z[:3] * 1e-3, column[:3], atol=1e-12)
            np.testing.assert_allclose(rot_z[3:], column[3:], atol=1e-12)


def test_ta40_identification_jacobian_is_the_corrected_appendix_a(ta40, q1000):
    em = ErrorModel(ta40)
    jac = em.jacobian(np.zeros(42), q1000)
    corrected = appendix_a.identification_jacobian(q1000, corrected=True)
    for m in column_map(corrected, jac):
        j = 6 * m.frame + ERROR_NAMES.index(m.error)
        assert np.abs(corrected[:, :, m.col - 1] - jac[:, :, j]).max() < 1e-9, m


def test_parameter_names_are_frame_dot_error(ta40):
    names = ErrorModel(ta40).names
    assert names[:3] == ["frame0.trans_x", "frame0.trans_y", "frame0.trans_z"]
    assert names[-1] == "frame6.rot_z" and len(names) == 42


def test_panda_chain_stops_at_the_hand_and_skips_the_fingers():
    em = ErrorModel(load_robot_by_name("panda"))
    assert em.joint_names == [f"panda_joint{i}" for i in range(1, 8)]
    assert em.n_parameters == 48


def test_bad_parameter_vectors_are_refused(ta40):
    em = ErrorModel(ta40)
    q = em.random_configurations(2)
    with pytest.raises(CalibrationError, match="42 entries"):
        em.positions_mm(np.zeros(41), q)
    x = np.zeros(42)
    x[7] = np.nan
    with pytest.raises(CalibrationError, match="frame1.trans_y"):
        em.positions_mm(x, q)


def test_sensitivities_equal_pinocchios_frame_kinematic_regressor(em):
    """Second independent check: Pinocchio's regressor of joint-placement variations.

    Pinocchio varies each joint placement on its right, in the joint's own frame; error
    frame k is that frame turned by the axis alignment A_k, so J_k = R_k Ad(A_k).
    """
    model, data = em.robot.model, em.robot.model.createData()
    q_chain = em.random_configurations(10, seed=8)
    jac = em.jacobian(np.zeros(em.n_parameters), q_chain, rows=6)
    jac[:, :3] *= 1e-3  # to metres
    translations = [6 * k + i for k in range(em.n_frames) for i in range(3)]
    jac[:, :, translations] *= 1e3  # per metre
    for qi, ji in zip(_full_q(em, q_chain), jac):
        pin.forwardKinematics(model, data, qi)
        pin.updateFramePlacements(model, data)
        regressor = pin.computeFrameKinematicRegressor(
            model, data, em.robot.tool_frame_id, pin.LOCAL_WORLD_ALIGNED)
        for k, joint in enumerate(em.chain):
            v = 6 * (joint - 1)
            expected = regressor[:, v:v + 6] @ em.alignments[k].action
            np.testing.assert_allclose(ji[:, 6 * k:6 * k + 6], expected, atol=1e-12)


def test_error_frames_of_the_ta40_are_its_dh_frames(ta40, q1000):
    em = ErrorModel(ta40)
    frames = em.error_frames(np.zeros(42), q1000[:20])
    for k in range(7):
        dh = frame_placements(ta40, q1000[:20], f"frame{k}")
        np.testing.assert_allclose(frames[:, k, :3, :3], dh[:, :3, :3], atol=1e-12)
        np.testing.assert_allclose(frames[:, k, :3, 3], dh[:, :3, 3] * 1e3, atol=1e-9)


def test_error_frames_carry_their_own_errors(em):
    """With errors, frame k moves by everything upstream and by its own E_k."""
    x = _errors(em, seed=11)
    q = em.random_configurations(5, seed=5)
    nominal_last = em.error_frames(np.zeros(em.n_parameters), q)[:, -1]
    perturbed_last = em.error_frames(x, q)[:, -1]
    np.testing.assert_allclose(perturbed_last[:, :3, 3], em.positions_mm(x, q), atol=1e-9)
    assert np.abs(perturbed_last[:, :3, 3] - nominal_last[:, :3, 3]).max() > 0.5


def test_error_frames_are_pinocchios_frames_of_the_augmented_model(em):
    """The error frames by array products equal, within round-off, each error frame's placement
    by Pinocchio's forwardKinematics of the augmented model, pose by pose, in both blocks of
    POSE_BLOCK + 4 poses (identification.linalg.POSE_BLOCK)."""
    x = _errors(em, seed=12)
    q = em.random_configurations(POSE_BLOCK + 4, seed=6)
    frames = em.error_frames(x, q)
    aug, _, joint_q, _, _ = em._augmented
    data = aug.createData()
    joints = [aug.getJointId(f"error_frame{k}") for k in range(em.n_frames)]
    for i in (0, 1, POSE_BLOCK - 1, POSE_BLOCK, POSE_BLOCK + 3):
        qa = em._augmented_q(x)
        qa[joint_q] = q[i]
        pin.forwardKinematics(aug, data, qa)
        for k, joint in enumerate(joints):
            expected = data.oMi[joint].homogeneous
            np.testing.assert_allclose(frames[i, k, :3, :3], expected[:3, :3], rtol=0, atol=1e-13)
            np.testing.assert_allclose(frames[i, k, :3, 3], expected[:3, 3] * 1e3, rtol=0, atol=1e-10)
            np.testing.assert_array_equal(frames[i, k, 3], [0.0, 0.0, 0.0, 1.0])


def test_a_geometric_calibration_and_its_record_build_no_augmented_model(monkeypatch):
    """Fit, checks, elimination, DH export and record of a geometric calibration all run on the
    chain's array products: the augmented Pinocchio model, and its data (4 ms a robot), are made
    only for a model whose errors change from pose to pose (issue 22)."""
    robot = load_robot(UR5_DATA / "robot.urdf")
    data = read_measurements(UR5_DATA / "calib.csv", 6)
    monkeypatch.setattr(ErrorModel, "_augmented", property(lambda self: pytest.fail("augmented model used")))
    monkeypatch.setattr(ErrorModel, "_augmented_model", lambda self: pytest.fail("augmented model built"))
    calibration = calibrate_measurements(robot, data, model="geometric")
    assert CalibrationRecord.from_calibration(robot, calibration).to_json()


def test_one_pose_calls_from_many_threads_give_the_numbers_of_one_call_over_all_poses(em):
    """Each thread keeps its own Pinocchio data per model (made once, not per call): poses
    evaluated one by one in four threads at once equal, to the bit, all poses in one call."""
    from concurrent.futures import ThreadPoolExecutor

    x = _errors(em, seed=5)
    q = np.random.default_rng(5).uniform(em.lower_rad, em.upper_rad, (64, em.n_joints))
    placements = ErrorModel(em.robot)._placements(x, q)  # a model of its own: data made for this call
    positions, jac = em.evaluate(x, q)

    def one(i: int) -> tuple:
        return em._placements(x, q[i:i + 1])[0], *(a[0] for a in em.evaluate(x, q[i:i + 1]))

    with ThreadPoolExecutor(4) as pool:
        results = list(pool.map(one, range(len(q))))
    np.testing.assert_array_equal(np.array([r[0] for r in results]), placements)
    np.testing.assert_array_equal(np.array([r[1] for r in results]), positions)
    np.testing.assert_array_equal(np.array([r[2] for r in results]), jac)


def test_an_error_model_that_has_evaluated_pickles_and_copies_to_the_same_numbers(ta40):
    """An evaluated model keeps a Pinocchio data per thread (a thread-local, which cannot be
    pickled): a calibration result sent to a spawned process, or deep-copied, still travels,
    and its copy evaluates to the same bits."""
    import copy
    import pickle

    em = ErrorModel(ta40)
    x = np.random.default_rng(4).normal(0.0, 1e-3, em.n_parameters)
    q = np.random.default_rng(5).uniform(-1.0, 1.0, (7, em.n_joints))
    expected = em.positions_mm(x, q)
    for other in (pickle.loads(pickle.dumps(em)), copy.deepcopy(em)):
        np.testing.assert_array_equal(other.positions_mm(x, q), expected)


def test_the_columns_asked_for_are_those_of_the_whole_jacobian(em):
    """evaluate(..., columns=c) computes only the columns c (in that order, repeated or not):
    the same numbers as the whole Jacobian's columns c within 1e-12 of each column's size,
    and the same positions to the bit."""
    x = _errors(em, seed=8)
    q = em.random_configurations(300, seed=8)
    positions, whole = em.evaluate(x, q)
    columns = np.array([5, 0, 17, 17, 3, em.n_parameters - 4])  # frame6.trans_z last
    some_positions, some = em.evaluate(x, q, columns=columns)
    np.testing.assert_array_equal(some_positions, positions)
    scale = np.abs(whole[:, :, columns]).max(axis=(0, 1))
    np.testing.assert_allclose(some / scale, whole[:, :, columns] / scale, rtol=0, atol=1e-12)
    _, six = em.evaluate(x, q, rows=6, columns=columns)
    np.testing.assert_allclose(six[:, :3], some, rtol=0, atol=1e-12 * scale.max())


@pytest.mark.parametrize("rows", [3, 6])
def test_the_batched_chain_gives_pinocchios_pose_by_pose_numbers(em, rows):
    """The Jacobian and positions from array products over blocks of poses (with the joint
    columns, and a block boundary among the poses) are those of one Pinocchio
    ``computeFrameJacobian`` per pose on the augmented model, within 1e-12 of each column's
    size; the placements those of ``forwardKinematics`` per pose."""

    x = _errors(em, seed=12)
    q = em.random_configurations(POSE_BLOCK + 40, seed=12)[POSE_BLOCK - 60:]
    per_pose = np.tile(x, (len(q), 1))
    positions, jac = em._evaluate_geometric(x, q, rows, with_joints=True)
    pin_positions, pin_jac = em._evaluate_per_pose(per_pose, q, rows, with_joints=True)
    np.testing.assert_allclose(positions, pin_positions, rtol=0, atol=1e-12 * np.abs(pin_positions).max())
    scale = np.maximum(np.abs(pin_jac).max(axis=(0, 1)), np.abs(pin_jac).max() * 1e-3)
    np.testing.assert_allclose(jac / scale, pin_jac / scale, rtol=0, atol=1e-12)
    placements = em._placements(x, q)
    expected = em.placements_per_pose(per_pose, q)
    np.testing.assert_allclose(placements[:, :3, :3], expected[:, :3, :3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(placements[:, :3, 3], expected[:, :3, 3], rtol=0,
                               atol=1e-12 * np.abs(expected[:, :3, 3]).max())


def test_the_batched_chain_moves_a_prismatic_joint_as_pinocchio_does(tmp_path):
    """A prismatic joint (metres) in the batched chain: Pinocchio's numbers pose by pose."""
    from identification.workflow import load_robot

    from .test_bad_input_units import PRISMATIC_ARM

    urdf = tmp_path / "rpr.urdf"
    urdf.write_text(PRISMATIC_ARM)
    em = ErrorModel(load_robot(urdf))
    x = _errors(em, seed=13)
    q = em.random_configurations(50, seed=13)
    positions, jac = em._evaluate_geometric(x, q, 6, with_joints=True)
    pin_positions, pin_jac = em._evaluate_per_pose(np.tile(x, (len(q), 1)), q, 6, with_joints=True)
    np.testing.assert_allclose(positions, pin_positions, rtol=0, atol=1e-9)
    np.testing.assert_allclose(jac, pin_jac, rtol=0, atol=1e-12 * np.abs(pin_jac).max())
