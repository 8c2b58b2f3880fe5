"""ISO 9283 AP and RP: the standard's formulas on hand-computed cases, the test points, before/after."""

from __future__ import annotations

import numpy as np
import pytest

from identification.iso9283 import Cube, cube_test_points, measured_iso9283, pose_characteristics


def test_ap_and_rp_equal_the_hand_computed_values():
    # two cycles at (1,0,0) and (3,0,0) for a command at the origin: mean (2,0,0), AP = 2;
    # l = (1, 1): l_bar = 1, S_l = 0, RP = 1
    two = pose_characteristics(np.array([[1.0, 0, 0], [3.0, 0, 0]]), np.zeros(3))
    assert (two.ap_mm, two.rp_mm) == (pytest.approx(2.0), pytest.approx(1.0))
    # three cycles (0,0,0), (0,3,0), (0,0,6): mean (0,1,2), AP = sqrt(5) from the origin;
    # l = sqrt(5), sqrt(8), sqrt(17): l_bar = 3.0625336, S_l = 0.9650554 (n - 1 = 2), RP = 5.9576998
    three = pose_characteristics(np.array([[0.0, 0, 0], [0, 3, 0], [0, 0, 6]]), np.zeros(3))
    assert three.ap_mm == pytest.approx(2.2360680, abs=1e-7)
    assert three.rp_mm == pytest.approx(5.9576998, abs=1e-6)


def test_p1_is_the_cube_centre_and_p2_to_p5_are_a_tenth_of_the_diagonal_from_the_plane_corners():
    points = cube_test_points(Cube(np.array([100.0, 0.0, 50.0]), 200.0))
    np.testing.assert_allclose(points[0], [100.0, 0.0, 50.0])
    diagonal = np.linalg.norm([200.0 * np.sqrt(2), 200.0])  # of the plane C1 C2 C7 C8
    corners = np.array([[0, -100, -50], [200, 100, -50], [200, 100, 150], [0, -100, 150]], float)
    for p, c in zip(points[1:], corners):
        assert np.linalg.norm(p - c) == pytest.approx(0.1 * diagonal)
        assert np.linalg.norm(p - points[0]) == pytest.approx(0.4 * diagonal)
    # all on the diagonal plane x - 100 = y
    np.testing.assert_allclose(points[:, 0] - 100.0, points[:, 1], atol=1e-12)


def test_repeated_measurements_are_grouped_by_pose_and_judged_against_each_model():
    def offset_model(shift):
        return lambda q: (np.array([q[0], q[1], 0.0]) + shift, np.zeros((3, 2)))

    q = np.array([[0.0, 0.0]] * 3 + [[1.0, 2.0]] * 3)
    measured = np.array([[0.5, 0, 0], [0.5, 0.1, 0], [0.5, -0.1, 0],
                         [1.5, 2, 0], [1.5, 2.1, 0], [1.5, 1.9, 0]])
    poses = measured_iso9283(offset_model(np.array([0.5, 0, 0])), offset_model(np.zeros(3)), q, measured,
                             np.array([1, 2, 3, 1, 2, 3]))
    assert len(poses) == 2
    for pose in poses:
        assert pose.before.ap_mm == pytest.approx(0.5) and pose.after.ap_mm == pytest.approx(0.0, abs=1e-12)
        assert pose.before.rp_mm == pose.after.rp_mm
