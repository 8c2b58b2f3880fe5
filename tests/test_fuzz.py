"""Random, corrupted and rescaled input: the project's own exception, or a right answer.

Each case asserts what comes back: a :class:`CalibrationError` that names the input (and,
for data in other units, the units), or a converged calibration with finite residuals,
and for rescaled data one whose predictions are as accurate as the noise allows.
"""

from __future__ import annotations

import math
import re
import tempfile

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from identification.data import MeasurementSet, format_measurements, read_measurements
from identification.kinematic_errors import ErrorModel
from identification.record import write_calibration
from identification.simulation import simulate
from identification.workflow import calibrate_measurements
from ta40_pin import CalibrationError, load_ta40

SETTINGS = settings(max_examples=60, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])

ROBOT = load_ta40()
EM = ErrorModel(ROBOT)
VALID = format_measurements(*(lambda e: (e.calibration.q_rad, e.calibration.positions_mm))(
    simulate(EM, n_poses=30, n_heldout=1, noise_mm=0.05, seed=0)))


def _refused_or_converged(data: MeasurementSet, **options):
    """Calibrate and write as the command line does: the refusal's message and None, or
    None and a calibration that converged with finite residuals and was written."""
    try:
        calibration = calibrate_measurements(ROBOT, data, **options)
        with tempfile.TemporaryDirectory() as scratch:
            write_calibration(f"{scratch}/out", ROBOT, calibration)  # refuses a fit that did not converge
    except CalibrationError as err:
        assert data.source in str(err), err  # every refusal names the data it refuses
        return str(err), None
    assert calibration.result.converged and np.isfinite(calibration.result.residuals_mm).all()
    return None, calibration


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
    if data is not None:  # still a valid file: the calibration must refuse it or converge
        _refused_or_converged(data, reject_outliers=False)


finite_or_not = st.floats(allow_nan=True, allow_infinity=True, width=64)


@st.composite
def measurement_arrays(draw):
    """Arrays that pass MeasurementSet's checks most of the time, so the calibration runs.

    Mostly (4 in 5) a TA-40 at 1-60 random poses within its limits, seen from anywhere
    within 3 m and turned at random, its points displaced by normal errors of 0 to 100 mm
    and up to 3 rows by up to a metre; else arbitrary finite numbers. One in 8 has a
    joint column too few or too many, or a position row too few. The choices are drawn
    from a generator seeded by hypothesis, so that their mix is the one stated here.
    """
    n = draw(st.integers(1, 60), "poses")
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1), "seed"))
    if rng.random() < 0.2:
        q = rng.uniform(-4, 4, (n, 6))
        p = rng.uniform(-5000, 5000, (n, 3)) * 10.0 ** rng.integers(-3, 3)
    else:
        q = EM.random_configurations(n, seed=int(rng.integers(2**31)))
        rotation = pin.Quaternion(*rng.normal(size=4)).normalized().toRotationMatrix()
        p = EM.positions_mm(np.zeros(EM.n_parameters), q) @ rotation.T + rng.uniform(-3000, 3000, 3)
        p += rng.normal(0.0, rng.choice([0.0, 0.05, 0.05, 1.0, 10.0, 100.0]), p.shape)
        blunders = rng.choice(n, int(rng.integers(0, min(3, n) + 1)), replace=False)
        p[blunders] += rng.uniform(-1000, 1000, (len(blunders), 3))
    shape = rng.choice(["right"] * 21 + ["joint too few", "joint too many", "row too few"])
    if shape == "joint too few":
        q = q[:, :-1]
    elif shape == "joint too many":
        q = np.hstack([q, q[:, :1]])
    elif shape == "row too few":
        p = p[:-1]
    return q, p


@SETTINGS
@given(arrays_=measurement_arrays())
def test_calibration_api_on_random_arrays(arrays_):
    q, p = arrays_
    try:
        data = MeasurementSet(q, p, "<random>")
    except CalibrationError as err:
        assert "<random>" in str(err) and "shape" in str(err)
        return
    _refused_or_converged(data, reject_outliers=False)


NOISE_MM = 0.05
ACCURATE_MM = 3 * NOISE_MM * math.sqrt(3)
"""A right fit predicts a pose better than one measurement of it (p parameters < 3N
coordinates), whose distance to the truth is NOISE_MM sqrt(3) RMS: three times that
bounds the held-out error of an accepted calibration whatever its poses."""


@settings(max_examples=15, deadline=None, derandomize=True)  # the same scales on every run
@given(scale=st.floats(min_value=1e-6, max_value=1e6), seed=st.integers(0, 1000))
@example(scale=1.0, seed=0)
@example(scale=1 / 25.4, seed=0)  # positions in inches read as mm
@example(scale=0.1, seed=0)  # centimetres
@example(scale=10.0, seed=0)
@example(scale=25.4, seed=1)
@example(scale=2.0, seed=2)
@example(scale=1e-3, seed=0)  # metres
def test_rescaled_data_are_refused_naming_the_units_or_calibrated_accurately(scale, seed):
    """Positions in other units read as mm: a refusal that names the units, or held-out
    predictions of the same simulated arm within ACCURATE_MM of the truth."""
    ex = simulate(EM, n_poses=40, n_heldout=40, noise_mm=NOISE_MM, seed=seed)
    data = MeasurementSet(ex.calibration.q_rad, ex.calibration.positions_mm * scale, "<scaled>")
    refusal, calibration = _refused_or_converged(data)
    if refusal is not None:
        assert re.search(r"unit|metre", refusal), refusal
        return
    error = calibration.result.predict_mm(ex.heldout.q_rad) - ex.heldout_true_mm
    assert np.sqrt(np.mean(np.sum(error**2, axis=1))) < ACCURATE_MM


def _huge_rotation() -> np.ndarray:
    x = np.zeros(EM.n_parameters)
    x[EM.layout.units.index("rad")] = 1e155  # its square overflows: the transforms gave NaN
    return x


@SETTINGS
@given(x=arrays(np.float64, st.integers(40, 44), elements=finite_or_not))
@example(x=_huge_rotation())
def test_error_model_on_random_parameter_vectors(x):
    """A vector of the right length with finite entries within a real error's bounds (1e9 mm,
    1e4 rad: far below where a square overflows, near 1e154) gives two tool positions, finite
    and at q = 0 both the same; any other vector is refused, naming the length or the entry."""
    from identification.kinematic_errors import MAX_ROTATION_RAD, MAX_TRANSLATION_MM

    bound = np.where(np.array(EM.layout.units) == "mm", MAX_TRANSLATION_MM, MAX_ROTATION_RAD)
    well_formed = len(x) == EM.n_parameters and bool(np.all(np.isfinite(x)) and np.all(np.abs(x) <= bound))
    try:
        positions = EM.positions_mm(x, np.zeros((2, 6)))
    except CalibrationError as err:
        assert not well_formed, err
        assert ("parameter vector" in str(err)) if len(x) != EM.n_parameters else ("parameter " in str(err))
        return
    assert well_formed
    assert positions.shape == (2, 3)
    np.testing.assert_array_equal(positions[0], positions[1])
    assert np.all(np.isfinite(positions)), positions


def test_valid_fixture_is_valid(tmp_path):
    assert _read(tmp_path, VALID.encode()) is not None


@pytest.mark.parametrize("flag", ["--angle-unit", "--length-unit"])
def test_unknown_units_are_refused_by_argparse(flag):
    from .test_cli import run

    code, _, err = run("calibrate", "x.csv", "--out", "y", flag, "furlong")
    assert code == 2 and "invalid choice" in err
