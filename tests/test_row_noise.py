"""A point file's per-row standard errors (``sigma_x_mm,sigma_y_mm,sigma_z_mm``, as import-bag
writes them) weigh each row in the fit: diag(median / sigma) per row, so the fit's noise scale
stays in mm. Equal sigmas give the fit without them; a row whose sigma is 10x larger weighs
100x less."""

from __future__ import annotations

import numpy as np
import pytest

from identification.data import DataFileError, MeasurementSet, read_measurements, write_measurements
from identification.estimation import fit_data
from identification.instruments import PointMeasurement, measurement_for
from identification.kinematic_errors import ErrorModel
from identification.redundancy import analytical_elimination
from identification.simulation import simulate
from identification.workflow import load_robot


@pytest.fixture(scope="module")
def experiment():
    robot = load_robot()
    return robot, simulate(ErrorModel(robot), n_poses=60, n_heldout=1, noise_mm=0.05, seed=4)


def _with_sigma(data: MeasurementSet, sigma: np.ndarray) -> MeasurementSet:
    return MeasurementSet(data.q_rad, data.positions_mm, data.source, data.lines, sigma=sigma)


def _fit(em: ErrorModel, data: MeasurementSet):
    model = measurement_for(em, data)
    return fit_data(em, data, model, analytical_elimination(em, model))[0]


def test_a_point_file_with_sigma_columns_round_trips(experiment, tmp_path):
    robot, ex = experiment
    sigma = np.full((len(ex.calibration), 3), 0.02)
    sigma[5] = [0.1, 0.2, 0.3]
    write_measurements(tmp_path / "d.csv", _with_sigma(ex.calibration, sigma))
    header = [line for line in (tmp_path / "d.csv").read_text().splitlines() if not line.startswith("#")][0]
    assert header.endswith("x,y,z,sigma_x_mm,sigma_y_mm,sigma_z_mm")
    back = read_measurements(tmp_path / "d.csv")
    assert back.measurement_kind == "point"
    np.testing.assert_allclose(back.sigma, sigma, rtol=0, atol=0)
    np.testing.assert_allclose(back.positions_mm, ex.calibration.positions_mm, rtol=0, atol=1e-12)
    assert back.subset([5]).sigma.tolist() == [[0.1, 0.2, 0.3]]
    assert read_measurements(tmp_path / "d.csv", length_unit="m").sigma[0, 0] == 0.02  # mm, as named


def test_a_sigma_that_is_not_a_positive_standard_error_is_refused_with_its_row(experiment, tmp_path):
    _, ex = experiment
    sigma = np.full((len(ex.calibration), 3), 0.02)
    sigma[2, 1] = 0.0
    write_measurements(tmp_path / "d.csv", _with_sigma(ex.calibration, np.abs(sigma) + (sigma == 0)))
    text = (tmp_path / "d.csv").read_text().replace(",1.0,0.02", ",0.0,0.02", 1)
    (tmp_path / "d.csv").write_text(text)
    with pytest.raises(DataFileError, match=r"sigma_y_mm at data row 3 is 0: a standard error"):
        read_measurements(tmp_path / "d.csv")


def test_equal_sigmas_give_the_fit_without_them(experiment):
    robot, ex = experiment
    em = ErrorModel(robot)
    plain = _fit(em, ex.calibration)
    weighted = _fit(em, _with_sigma(ex.calibration, np.full((len(ex.calibration), 3), 0.03)))
    np.testing.assert_allclose(weighted.x, plain.x, rtol=0, atol=1e-9)
    assert weighted.sigma_mm == pytest.approx(plain.sigma_mm, rel=1e-9)


def test_a_row_with_a_ten_times_larger_sigma_weighs_a_hundred_times_less(experiment):
    """A blunder in row 7 moves the fitted tool points; stating that row's sigma 10x larger moves
    them ~100x less (its weight in the normal equations is 1/100 of the others')."""
    robot, ex = experiment
    em = ErrorModel(robot)
    q = ex.calibration.q_rad
    positions = ex.calibration.positions_mm.copy()
    positions[7] += [3.0, -2.0, 2.0]
    bad = MeasurementSet(q, positions, lines=ex.calibration.lines)
    reference = _fit(em, ex.calibration).predict_mm(q)  # in the instrument's frame

    def shift(sigma: np.ndarray) -> float:
        return float(np.sqrt(np.mean((_fit(em, _with_sigma(bad, sigma)).predict_mm(q) - reference) ** 2)))

    sigma = np.full((len(bad), 3), 0.05)
    shift_equal = shift(sigma)
    sigma[7] *= 10.0
    shift_down = shift(sigma)
    assert 30.0 < shift_equal / shift_down < 300.0, (shift_equal, shift_down)
    assert PointMeasurement().whitening(_with_sigma(bad, sigma))[7, 0, 0] == pytest.approx(0.1)


def test_a_noise_model_beside_the_files_sigmas_is_refused(experiment):
    from identification.instruments import MeasurementOptions, TrackerNoise
    from ta40_pin.errors import ParameterError

    robot, ex = experiment
    data = _with_sigma(ex.calibration, np.full((len(ex.calibration), 3), 0.03))
    with pytest.raises(ParameterError, match="a second noise model"):
        measurement_for(ErrorModel(robot), data, options=MeasurementOptions(noise=TrackerNoise()))
