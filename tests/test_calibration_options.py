"""calibrate_measurements takes its options as one frozen CalibrationOptions or as keywords,
and errors_about names the file in a lower layer's error without losing what it carries."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from identification import CalibrationOptions, calibrate_measurements, load_robot
from identification.kinematic_errors import ErrorModel
from identification.simulation import simulate
from ta40_pin.errors import CalibrationError, ParameterError, TooFewPosesError, errors_about


@pytest.fixture(scope="module")
def setting():
    robot = load_robot()
    return robot, simulate(ErrorModel(robot), n_poses=30, n_heldout=1, noise_mm=0.05, seed=3).calibration


def test_options_and_keywords_give_the_same_calibration(setting):
    robot, data = setting
    options = CalibrationOptions(model="geometric", reject_outliers=False, axis_tolerance_mm=2.0)
    by_options = calibrate_measurements(robot, data, options)
    by_keywords = calibrate_measurements(robot, data, model="geometric", reject_outliers=False,
                                         axis_tolerance_mm=2.0)
    np.testing.assert_array_equal(by_options.result.x, by_keywords.result.x)
    np.testing.assert_array_equal(by_options.result.std, by_keywords.result.std)
    assert by_options.warnings == by_keywords.warnings and by_options.requested_model == "geometric"


def test_keywords_override_the_options_they_name_and_keep_the_others(setting):
    robot, data = setting
    options = CalibrationOptions(model="compliance", reject_outliers=False)
    calibration = calibrate_measurements(robot, data, options, model="geometric")
    assert calibration.requested_model == "geometric" and calibration.outlier_decision == ""
    assert options.model == "compliance"  # the caller's options are not changed


def test_every_option_has_a_default_and_a_doc():
    """The defaults are the command line's: an empty CalibrationOptions is a default calibration."""
    import ast
    import inspect

    source = inspect.getsource(CalibrationOptions)
    body = ast.parse(source).body[0].body
    documented = {node.target.id for node, doc in zip(body, body[1:])
                  if isinstance(node, ast.AnnAssign) and isinstance(doc, ast.Expr)
                  and isinstance(doc.value, ast.Constant)}
    fields = dataclasses.fields(CalibrationOptions)
    assert {f.name for f in fields} == documented
    assert all(f.default is not dataclasses.MISSING for f in fields)
    with pytest.raises(dataclasses.FrozenInstanceError):
        CalibrationOptions().model = "geometric"  # type: ignore[misc]


def test_an_unknown_option_is_a_type_error_as_an_unknown_keyword_was(setting):
    robot, data = setting
    with pytest.raises(TypeError):
        calibrate_measurements(robot, data, reject_outlier=False)


@pytest.mark.parametrize("options", [dict(outlier_threshold=0.0), dict(outlier_threshold=float("nan")),
                                     dict(model="quadratic")])
def test_bad_options_are_refused_at_construction(options):
    with pytest.raises(ParameterError):
        CalibrationOptions(**options)


def test_errors_about_names_the_source_and_keeps_the_error():
    with pytest.raises(TooFewPosesError) as caught:
        with errors_about("calib.csv"):
            raise TooFewPosesError(5, 25, 3)
    err = caught.value
    assert str(err).startswith("calib.csv: 5 poses give 15 equations") and err.source == "calib.csv"
    assert (err.n_poses, err.n_parameters, err.rows) == (5, 25, 3)
    assert isinstance(err.__cause__, TooFewPosesError) and err.__cause__.source is None


def test_errors_about_leaves_other_exceptions_and_a_quiet_block_alone():
    with pytest.raises(ValueError, match="^plain$"):
        with errors_about("calib.csv"):
            raise ValueError("plain")
    with errors_about("calib.csv"):
        pass
    assert issubclass(TooFewPosesError, CalibrationError)
