"""Appendix A closed forms against Pinocchio and against a plain DH product."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from ta40_pin import TA40_DH, appendix_a, dh_transforms, tool_jacobians, tool_positions_m
from ta40_pin.generalized_errors import ERROR_NAMES
from ta40_pin.verify import column_map, error_sensitivities, sensitivity_fd_error, verify

from .conftest import REPO, SEED_TEXT


@pytest.mark.skipif(not SEED_TEXT.exists(), reason="the seed document is not beside the repo")
def test_printed_expressions_are_the_seed_transcribed_verbatim():
    sys.path.insert(0, str(REPO / "scripts"))
    from transcribe_appendix_a import transcribe

    assert transcribe(SEED_TEXT.read_text()) == appendix_a.PRINTED


def test_appendix_prints_147_scalars():
    labels = appendix_a.labels()
    assert labels[:3] == ["X", "Y", "Z"]
    assert sum(label.startswith("J(") for label in labels) == 18
    assert sum(label.startswith("Jid(") for label in labels) == 3 * 42


def test_printed_position_and_jacobian_equal_pinocchio(ta40, q1000):
    position = appendix_a.tool_position_mm(q1000)
    assert np.abs(position - tool_positions_m(ta40, q1000) * 1e3).max() < 1e-9
    jac = appendix_a.jacobian(q1000)
    assert np.abs(jac - tool_jacobians(ta40, q1000, rows=3) * 1e3).max() < 1e-9


def test_dh_table_reproduces_printed_xyz_and_no_other_twists_do(q1000):
    """The recovered twists are the only ones in {0, +-90, 180} deg that fit X, Y, Z."""
    matches = appendix_a.recover_twist_angles(q1000[:50])
    assert matches == [tuple(j.alpha_rad for j in TA40_DH.joints[:5])]


def _numpy_sensitivities(q):
    """Error sensitivities from the plain DH product: independent of Pinocchio."""
    frames = dh_transforms(TA40_DH, q)
    p = frames[:, 6, :3, 3]
    cols = []
    for k in range(7):
        rot, origin = frames[:, k, :3, :3], frames[:, k, :3, 3]
        cols += [rot[:, :, i] for i in range(3)]
        cols += [np.cross(rot[:, :, i], p - origin) for i in range(3)]
    return np.stack(cols, axis=-1)


def test_pinocchio_sensitivities_equal_the_dh_product_and_finite_differences(ta40, q1000):
    sens = error_sensitivities(ta40, q1000)
    assert np.abs(sens - _numpy_sensitivities(q1000)).max() < 1e-9
    assert sensitivity_fd_error(q1000[:30], sens[:30]) < 1e-5


def test_corrected_identification_jacobian_equals_the_sensitivities_under_the_map(q1000):
    corrected = appendix_a.identification_jacobian(q1000, corrected=True)
    sens = _numpy_sensitivities(q1000)
    for m in column_map(corrected, sens):
        j = 6 * m.frame + ERROR_NAMES.index(m.error)
        assert np.abs(corrected[:, :, m.col - 1] - sens[:, :, j]).max() < 1e-9, m


def test_frame0_rotation_columns_are_axis_cross_printed_position(q1000):
    """Known answer: a base rotation about axis e moves the point by e x p."""
    p = appendix_a.tool_position_mm(q1000, corrected=True)
    jid = appendix_a.identification_jacobian(q1000, corrected=True)
    for col, axis in ((4, [0, 1, 0]), (5, [0, 0, 1]), (6, [1, 0, 0])):
        expected = np.cross(np.broadcast_to(axis, p.shape), p)
        assert np.abs(jid[:, :, col - 1] - expected).max() < 1e-9


def test_column_map_recovers_a_shuffled_order(q1000):
    """Shuffle the sensitivities: the map must find every error at its new column."""
    sens = _numpy_sensitivities(q1000[:200])
    perm = np.random.default_rng(7).permutation(42)
    mapping = column_map(sens[:, :, perm], sens)
    for m in mapping:
        found = 6 * m.frame + ERROR_NAMES.index(m.error)
        same = np.abs(sens[:, :, found] - sens[:, :, perm[m.col - 1]]).max() < 1e-9
        assert same, m


def test_printed_errors_are_exactly_the_corrected_entries():
    result = verify(n_configurations=1000, seed=3, check_fd=False)
    wrong = {e.label for e in result.disagreeing}
    assert wrong == set(appendix_a.CORRECTED)
    assert all(e.max_abs_error > 1.0 for e in result.disagreeing)


def test_corrected_closed_forms_agree_everywhere():
    result = verify(n_configurations=2000, seed=11, corrected=True, check_fd=False)
    assert result.disagreeing == []
    assert len(result.entries) == 147


def test_closed_forms_refuse_bad_configurations():
    with pytest.raises(appendix_a.InputShapeError):
        appendix_a.tool_position_mm(np.zeros(6))
    with pytest.raises(appendix_a.NonFiniteError):
        appendix_a.jacobian(np.full((2, 6), np.inf))


def test_verify_command_prints_one_json_object(capsys):
    from identification.cli import main

    assert main(["verify", "--json", "--configurations", "1000"]) == 0
    report = json.loads(capsys.readouterr().out)
    labels = [e["label"] for e in report["entries"]]
    assert labels == appendix_a.labels()
    assert {"label", "agrees", "max_abs_error"} <= set(report["entries"][0])
    assert [c["col"] for c in report["column_map"]] == list(range(1, 43))
    assert {c["error"] for c in report["column_map"]} == set(ERROR_NAMES)
    assert all(0 <= c["frame"] <= 6 for c in report["column_map"])
    assert report["corrected_forms"]["all_agree"] is True
    assert set(report["corrected_forms"]["max_abs_error"]) == set(appendix_a.CORRECTED)
    assert max(report["corrected_forms"]["max_abs_error"].values()) < 1e-9


def test_verify_command_prints_a_readable_table(capsys):
    from identification.cli import main

    assert main(["verify", "--configurations", "1000"]) == 0
    out = capsys.readouterr().out
    assert f"{147 - len(appendix_a.CORRECTED)} of 147 entries agree" in out
    assert "Jid(3,38)" in out
