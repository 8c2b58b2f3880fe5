"""Random and corrupted input raises only the project's own exceptions."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from identification.data import MeasurementSet, format_measurements, read_measurements
from identification.error_model import ErrorModel
from identification.simulation import simulate
from identification.workflow import calibrate_measurements
from ta40_pin import CalibrationError, load_ta40

SETTINGS = settings(max_examples=60, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])

ROBOT = load_ta40()
EM = ErrorModel(ROBOT)
VALID = format_measurements(*(lambda e: (e.calibration.q_rad, e.calibration.positions_mm))(
    simulate(EM, n_poses=30, n_heldout=1, noise_mm=0.05, seed=0)))


def _read(tmp_path, payload: bytes):
    path = tmp_path / "fuzz.csv"
    path.write_bytes(payload)
    try:
        data = read_measurements(path, n_joints=6)
    except CalibrationError as err:
        assert "fuzz.csv" in str(err)
        return None
    assert data.q_rad.shape[1] == 6 and np.all(np.isfinite(data.q_rad))
    return data


@SETTINGS
@given(payload=st.binary(max_size=400))
def test_reader_on_random_bytes(tmp_path, payload):
    _read(tmp_path, payload)


@SETTINGS
@given(text=st.text(alphabet="q0123456789,.-+eE#xyzna \n\tinf", max_size=300))
def test_reader_on_csv_like_text(tmp_path, text):
    _read(tmp_path, text.encode())


@SETTINGS
@given(
    position=st.integers(min_value=0, max_value=len(VALID) - 1),
    junk=st.text(max_size=6),
    cut=st.booleans(),
)
def test_reader_on_corrupted_valid_files(tmp_path, position, junk, cut):
    text = VALID[:position] + junk + ("" if cut else VALID[position + 1:])
    data = _read(tmp_path, text.encode("utf-8", "surrogatepass"))
    if data is not None:  # still a valid file: the calibration must not crash either
        try:
            calibrate_measurements(ROBOT, data, reject_outliers=False)
        except CalibrationError:
            pass


finite_or_not = st.floats(allow_nan=True, allow_infinity=True, width=64)


@SETTINGS
@given(
    q=arrays(np.float64, st.tuples(st.integers(0, 40), st.sampled_from([5, 6, 7])), elements=finite_or_not),
    p=arrays(np.float64, st.tuples(st.integers(0, 40), st.sampled_from([2, 3])), elements=finite_or_not),
)
def test_calibration_api_on_random_arrays(q, p):
    try:
        calibrate_measurements(ROBOT, MeasurementSet(q, p, "<random>"), reject_outliers=False)
    except CalibrationError:
        pass


@settings(max_examples=15, deadline=None)
@given(scale=st.floats(min_value=1e-6, max_value=1e6), seed=st.integers(0, 1000))
def test_calibration_api_on_rescaled_real_looking_data(scale, seed):
    ex = simulate(EM, n_poses=30, n_heldout=1, noise_mm=0.05, seed=seed)
    data = MeasurementSet(ex.calibration.q_rad, ex.calibration.positions_mm * scale, "<scaled>")
    try:
        calibrate_measurements(ROBOT, data)
    except CalibrationError:
        pass


@SETTINGS
@given(x=arrays(np.float64, st.integers(40, 44), elements=finite_or_not))
def test_error_model_on_random_parameter_vectors(x):
    try:
        EM.positions_mm(x, np.zeros((2, 6)))
    except CalibrationError:
        pass


def test_valid_fixture_is_valid(tmp_path):
    assert _read(tmp_path, VALID.encode()) is not None


@pytest.mark.parametrize("flag", ["--angle-unit", "--length-unit"])
def test_unknown_units_are_refused_by_argparse(flag):
    from .test_cli import run

    code, _, err = run("calibrate", "x.csv", "--out", "y", flag, "furlong")
    assert code == 2 and "invalid choice" in err
