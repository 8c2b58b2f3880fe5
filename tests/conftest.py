"""Shared fixtures: the nominal TA-40, fixed-seed random configurations, and the plain
least-squares reference that bounds the accuracy checks on the real UR5 data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ta40_pin import load_ta40

REPO = Path(__file__).resolve().parent.parent

SLOW_MODULES = {
    "test_hard_cases.py": "each case against scipy's plain complete fit (30 s a case)",
    "test_notebooks.py": "every notebook executed from its source",
    "test_consumers.py": "the matrix of models x instruments x commands",
    "test_fuzz.py": "hypothesis over the reader and the API",
    "test_heldout_accuracy.py": "the stated accuracy against held-out data on twins and the UR5",
    "test_nothing_hangs.py": "signals sent to long runs",
    "test_hostile_inputs.py": "the hostile battery: 1e308 in every column of every input kind",
    "test_bad_input_units.py": "every unit of every instrument, through whole calibrations",
    "test_report.py": "report pages with their figures rendered",
    "test_viewer.py": "the 3D scene, in a browser",
    "test_residual_gp.py": "the residual GP on the real UR5's halves and test poses",
    "test_model_choice_clean_rows.py": "the real UR5 with blunders, at every outlier threshold",
    "test_lint.py": "mypy on both packages (20 s) and ruff",
    "test_history.py": "calibrations into a history, drift between them, two processes at once",
    "test_drift_twins.py": "drift on hard twins: 18 poses, a joint that hardly moved, 20 no-drift pairs",
    "test_board.py": "a board on the tool through calibrate, validate, predict and report",
    "test_eye_in_hand.py": "a camera on the tool through calibrate, validate and predict, and from images",
    "test_ros_export.py": "the UR5 calibration exported and rebuilt as ur_description does",
    "test_bag_images.py": "camera images out of bags written for the test",
    "test_simulate_images.py": "a board on a simulated arm rendered, detected, calibrated (--images)",
    "test_board_intrinsics.py": "the camera's intrinsics with the arm: 5 seeds, two distortion choices",
}
"""Test modules of the second command (``pytest -m slow``): statistical checks, matrices and
long runs. The README's test command (``pytest -m "not slow"``) leaves them out; CI runs both."""


def pytest_collection_modifyitems(config, items) -> None:
    """Mark every test of :data:`SLOW_MODULES` ``slow`` (a test may also be marked by hand)."""
    for item in items:
        if item.path.name in SLOW_MODULES:
            item.add_marker(pytest.mark.slow)
SEED_TEXT = REPO.parent / "shared" / "seed" / "000_25d8bce8f91d90d7.txt"
UR5_DATA = REPO / "data" / "ur5_gts3800"


@pytest.fixture(scope="session")
def ta40():
    return load_ta40()


@pytest.fixture(scope="session")
def q1000(ta40):
    return ta40.random_configurations(1000, seed=12345)


@pytest.fixture
def rng():
    return np.random.default_rng(2024)


def plain_heldout_rms_mm(robot, calib, valid, rows=None) -> float:
    """Held-out RMS distance on ``valid`` of a plain least-squares fit to ``calib`` (its
    ``rows`` only, if given): scipy's ``least_squares`` (x_scale="jac") on the
    structurally identifiable parameters, every given row kept, no outlier rejection and
    no parameter kept at nominal (:func:`identification.reference.plain_fit`). The
    complete redundant model gives the same held-out RMS on the UR5 data to 0.1% but
    takes 1,000 evaluations instead of 10."""
    from identification.kinematic_errors import ErrorModel
    from identification.redundancy import analytical_elimination
    from identification.reference import plain_fit

    em = ErrorModel(robot)
    rows = slice(None) if rows is None else rows
    fit = plain_fit(em, calib.q_rad[rows], calib.positions_mm[rows], analytical_elimination(em, "position"))
    assert fit.converged
    return float(np.sqrt(np.mean(np.sum((fit.predict_mm(valid.q_rad) - valid.positions_mm) ** 2, axis=1))))


PLAIN_FIT_MARGIN = 1.01
"""The calibration's held-out RMS may exceed the plain fit's on the same rows by 1%."""


@pytest.fixture(scope="session")
def ur5_plain_rms_mm():
    """The plain fit's held-out RMS on the UR5's valid.csv, from calib.csv (0.1144 mm)."""
    from identification import load_robot, read_measurements

    calib, valid = (read_measurements(UR5_DATA / name, 6) for name in ("calib.csv", "valid.csv"))
    return plain_heldout_rms_mm(load_robot(UR5_DATA / "robot.urdf"), calib, valid)


def pinocchio_tool_positions_mm(robot, q_chain: np.ndarray) -> np.ndarray:
    """The tool position of ``robot`` by Pinocchio itself (its URDF as read, no predictor
    code of the project), mm: the independent reference of the compensation and DH tests."""
    import pinocchio as pin

    from identification.kinematic_errors import ErrorModel

    em = ErrorModel(robot)
    model, data = robot.model, robot.model.createData()
    out = []
    for q in q_chain:
        full = pin.neutral(model)
        full[em.q_indices] = q
        pin.forwardKinematics(model, data, full)
        out.append(pin.updateFramePlacement(model, data, robot.tool_frame_id).translation * 1e3)
    return np.array(out)
