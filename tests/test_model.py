"""The TA-40 model: DH table, generated URDF, Pinocchio kinematics, perturbations."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
import yourdfpy
from scipy.spatial.transform import Rotation

from ta40_pin import (
    TA40_DH,
    TA40_URDF_PATH,
    InputShapeError,
    NonFiniteError,
    Robot,
    UnknownFrameError,
    URDFError,
    dh_to_urdf,
    dh_transforms,
    frame_placements,
    ta40_from_dh,
    tool_jacobians,
    tool_positions_m,
)


def test_committed_urdf_is_what_the_table_generates():
    assert TA40_URDF_PATH.read_text() == dh_to_urdf(TA40_DH), (
        "urdf/ta40.urdf drifted from the DH table: run `ta40-calib make-urdf`"
    )


def test_make_urdf_command_regenerates_the_file_byte_identically(tmp_path):
    from identification.cli import main

    out = tmp_path / "ta40.urdf"
    assert main(["make-urdf", "--out", str(out)]) == 0
    assert out.read_bytes() == TA40_URDF_PATH.read_bytes()


def test_pinocchio_frames_equal_the_plain_dh_product(ta40, q1000):
    """Every DH frame from Pinocchio equals the product of DH matrices (numpy)."""
    expected = dh_transforms(TA40_DH, q1000)
    for i in range(7):
        placement = frame_placements(ta40, q1000, f"frame{i}")
        assert np.abs(placement[:, :3, :3] - expected[:, i, :3, :3]).max() < 1e-12
        assert np.abs(placement[:, :3, 3] * 1e3 - expected[:, i, :3, 3]).max() < 1e-9


def test_yourdfpy_and_pinocchio_give_the_same_forward_kinematics(ta40, q1000):
    urdf = yourdfpy.URDF.load(str(TA40_URDF_PATH), load_meshes=False, build_scene_graph=True)
    names = ta40.joint_names
    for q in q1000[:50]:
        urdf.update_cfg(dict(zip(names, q)))
        for frame in ("frame3", "tool"):
            from_yourdfpy = urdf.get_transform(frame, "base_link")
            np.testing.assert_allclose(
                frame_placements(ta40, q, frame), from_yourdfpy, atol=1e-12
            )


def test_tool_frame_is_the_origin_of_frame6(ta40, q1000):
    np.testing.assert_array_equal(
        frame_placements(ta40, q1000[:5], "tool"), frame_placements(ta40, q1000[:5], "frame6")
    )


def test_jacobians_equal_finite_differences(ta40, q1000):
    step = 1e-6
    for q in q1000[:20]:
        jac = tool_jacobians(ta40, q, rows=6)
        for j in range(6):
            dq = np.zeros(6)
            dq[j] = step
            plus, minus = frame_placements(ta40, q + dq), frame_placements(ta40, q - dq)
            lin = (plus[:3, 3] - minus[:3, 3]) / (2 * step)
            ang = pin.log3(plus[:3, :3] @ minus[:3, :3].T) / (2 * step)
            np.testing.assert_allclose(jac[:3, j], lin, atol=1e-8)
            np.testing.assert_allclose(jac[3:, j], ang, atol=1e-8)


def test_vectorised_calls_equal_single_calls(ta40, q1000):
    q = q1000[:7]
    batch_p, batch_j = tool_positions_m(ta40, q), tool_jacobians(ta40, q, rows=3)
    assert batch_p.shape == (7, 3) and batch_j.shape == (7, 3, 6)
    for k in range(7):
        np.testing.assert_array_equal(batch_p[k], tool_positions_m(ta40, q[k]))
        np.testing.assert_array_equal(batch_j[k], tool_jacobians(ta40, q[k], rows=3))


def test_zero_offsets_give_the_nominal_model_exactly(ta40, q1000):
    zero = TA40_DH.with_offsets(np.zeros(6), np.zeros(6), np.zeros(6), np.zeros(6))
    assert dh_to_urdf(zero, np.zeros((7, 6))) == dh_to_urdf(TA40_DH)
    np.testing.assert_array_equal(
        tool_positions_m(ta40_from_dh(zero, np.zeros((7, 6))), q1000),
        tool_positions_m(ta40, q1000),
    )


def test_dh_offsets_match_the_plain_product_of_the_offset_table(rng, q1000):
    table = TA40_DH.with_offsets(
        dtheta_rad=rng.normal(0, 0.01, 6),
        dd_mm=rng.normal(0, 2, 6),
        da_mm=rng.normal(0, 2, 6),
        dalpha_rad=rng.normal(0, 0.01, 6),
    )
    robot = ta40_from_dh(table)
    expected = dh_transforms(table, q1000)[:, 6, :3, 3]
    assert np.abs(tool_positions_m(robot, q1000) * 1e3 - expected).max() < 1e-9
    # Offsets moved the tool by millimetres: the test would see a missing offset.
    nominal = dh_transforms(TA40_DH, q1000)[:, 6, :3, 3]
    assert np.abs(expected - nominal).max() > 1.0


def _error_matrix(e):
    """E(e) = translate by t (mm), then rotate by rotation vector r: 4x4, mm."""
    m = np.eye(4)
    m[:3, :3] = Rotation.from_rotvec(e[3:]).as_matrix()
    m[:3, 3] = e[:3]
    return m


def test_generalized_errors_are_exact_rigid_transforms_between_dh_frames(rng, q1000):
    """T = E0 A1 E1 ... A6 E6, composed independently with scipy rotations."""
    errors = np.hstack([rng.normal(0, 1.0, (7, 3)), rng.normal(0, np.radians(0.5), (7, 3))])
    robot = ta40_from_dh(TA40_DH, errors)
    nominal = dh_transforms(TA40_DH, q1000)
    for k in (0, 1, 500, 999):
        t = _error_matrix(errors[0])
        for i in range(1, 7):
            a_i = np.linalg.inv(nominal[k, i - 1]) @ nominal[k, i]
            t = t @ a_i @ _error_matrix(errors[i])
        got = frame_placements(robot, q1000[k])
        np.testing.assert_allclose(got[:3, :3], t[:3, :3], atol=1e-12)
        np.testing.assert_allclose(got[:3, 3] * 1e3, t[:3, 3], atol=1e-9)


def test_building_a_perturbed_arm_leaves_the_nominal_one_untouched(ta40, q1000):
    before = tool_positions_m(ta40, q1000[:10])
    ta40_from_dh(TA40_DH, np.full((7, 6), 0.01))
    np.testing.assert_array_equal(tool_positions_m(ta40, q1000[:10]), before)


def test_wrong_shapes_and_nan_are_refused_with_the_project_errors(ta40):
    with pytest.raises(InputShapeError, match=r"\(6,\) or \(N, 6\)"):
        tool_positions_m(ta40, np.zeros(5))
    with pytest.raises(InputShapeError):
        tool_jacobians(ta40, np.zeros((3, 7)))
    q = np.zeros((4, 6))
    q[2, 3] = np.nan
    with pytest.raises(NonFiniteError, match=r"\(2, 3\)"):
        tool_positions_m(ta40, q)
    with pytest.raises(InputShapeError, match="errors_mm_rad"):
        ta40_from_dh(TA40_DH, np.zeros((6, 6)))


def test_unknown_frame_lists_the_frames_that_exist(ta40):
    with pytest.raises(UnknownFrameError) as info:
        frame_placements(ta40, np.zeros(6), "flange")
    assert "frame3" in str(info.value) and "tool" in str(info.value)
    with pytest.raises(UnknownFrameError):
        Robot.from_urdf(TA40_URDF_PATH, tool_frame="gripper")


def test_unreadable_and_malformed_urdf_are_reported_with_their_path(tmp_path):
    with pytest.raises(URDFError, match="missing.urdf"):
        Robot.from_urdf(tmp_path / "missing.urdf")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'>")
    with pytest.raises(URDFError, match="bad.urdf"):
        Robot.from_urdf(bad)


def test_joint_limits_default_from_the_table_and_can_be_overridden():
    table = TA40_DH.with_limits(-np.ones(6), np.ones(6))
    robot = ta40_from_dh(table)
    np.testing.assert_array_equal(robot.lower_rad, -np.ones(6))
    np.testing.assert_array_equal(robot.upper_rad, np.ones(6))
    q = robot.random_configurations(200, seed=1)
    assert q.min() >= -1 and q.max() <= 1
    with pytest.raises(InputShapeError):
        TA40_DH.with_limits(np.zeros(5), np.ones(5))


def test_perturbation_round_trips_back_to_the_nominal_arm(rng, q1000):
    """Offsets then their negatives give the nominal table; a URDF read back is the same arm."""
    d = [rng.normal(0, s, 6) for s in (0.01, 2.0, 2.0, 0.01)]
    there = TA40_DH.with_offsets(*d)
    back = there.with_offsets(*[-x for x in d])
    for a, b in zip(back.joints, TA40_DH.joints):
        assert a.a_mm == pytest.approx(b.a_mm, abs=1e-12)
        assert a.alpha_rad == pytest.approx(b.alpha_rad, abs=1e-15)
        assert a.theta_offset_rad == pytest.approx(b.theta_offset_rad, abs=1e-15)
    errors = np.hstack([rng.normal(0, 1.0, (7, 3)), rng.normal(0, 0.01, (7, 3))])
    text = dh_to_urdf(there, errors)
    reread = Robot.from_urdf(text)
    assert dh_to_urdf(there, errors) == reread.urdf
    np.testing.assert_allclose(
        tool_positions_m(reread, q1000), tool_positions_m(ta40_from_dh(there, errors), q1000), atol=1e-15)
    np.testing.assert_allclose(
        tool_positions_m(ta40_from_dh(back), q1000), tool_positions_m(ta40_from_dh(), q1000), atol=1e-12)


def test_an_error_located_at_its_file_keeps_its_class_and_fields():
    from ta40_pin.errors import TooFewPosesError

    err = TooFewPosesError(5, 25, 3).at("calib.csv")
    assert isinstance(err, TooFewPosesError) and (err.n_poses, err.n_parameters, err.rows) == (5, 25, 3)
    assert str(err).startswith("calib.csv: 5 poses give 15 equations") and err.source == "calib.csv"
