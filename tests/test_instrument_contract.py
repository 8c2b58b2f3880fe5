"""An instrument is one file plus one registry line: a new kind, defined here alone, runs
through calibrate, validate, predict and report without a change to the package, on the
command line (in-process) and through the Python API. The package's
:class:`~identification.data.MeasurementSet` holds its readings as it holds any instrument's:
the joints and an observation matrix, here one column, ``length``.

The instrument: a ballbar, a 1-D gauge that measures the length between the tool point and
a pivot fixed in the cell (its 3 coordinates, mm in the robot's root frame, are the
instrument's parameters, estimated with the arm). A length sees no registration: the arm's
base placement (frame 0) moves the tool point as a motion of the pivot does (its
translations) or not at all (a rotation about the pivot), so frame 0's six errors are its
structural eliminations, with a point's (the tool frame's rotations do not move the point).
The redundancy analysis's numerical rank must agree with those rules.

The truth is simulated here, not by the model: tool points of a true arm (errors in frames
2..n: frames 0 and 1 hold errors a length cannot tell from a pivot elsewhere), their
distances to a true pivot plus noise.
"""

from __future__ import annotations

import json
from typing import Any, ClassVar

import numpy as np
import pytest

from identification.calibrated_model import CalibratedModel
from identification.cli.args import MEASUREMENT_KINDS
from identification.data import DataFileError, MeasurementSet, read_measurements, write_measurements
from identification.elimination import Elimination
from identification.instruments import (
    MEASUREMENT_MODELS,
    MeasurementModel,
    PointMeasurement,
    RecordPositions,
)
from identification.instruments.base import Array, Cells, Linearization
from identification.kinematic_errors import ErrorModel
from identification.parameters import Parameter, ParameterLayout
from identification.record import CalibrationRecord, read_calibration
from identification.redundancy import analytical_elimination, numerical_elimination
from identification.registration import Registration
from identification.report import write_report
from identification.simulation import random_errors
from identification.validation import validate
from identification.workflow import calibrate_measurements, load_robot

NOISE_MM = 0.01
TRUE_PIVOT_MM = np.array([450.0, -250.0, 200.0])


class BallbarMeasurement(MeasurementModel):
    """A length (mm) between the tool point and a pivot fixed in the robot's root frame."""

    kind: ClassVar[str] = "ballbar"
    rows = 1
    position_rows: tuple[int, ...] = ()
    reading_size = 1
    reading_columns: ClassVar[tuple[str, ...]] = ("length",)
    header: ClassVar[str] = "q1..qn,length"
    compared: ClassVar[str] = "ballbar lengths"
    tool_points: ClassVar[bool] = False

    def __init__(self, design_pivot_mm: Any = (500.0, 0.0, 300.0)):
        self.design_pivot_mm = np.asarray(design_pivot_mm, float)

    @classmethod
    def parse(cls, path: str, values: Array, lines: tuple[int, ...], mm_per_unit: float) -> Cells:
        return Cells(values * mm_per_unit)

    @property
    def instrument_layout(self) -> ParameterLayout:
        return ParameterLayout(tuple(Parameter("pivot", "position", axis, "mm") for axis in "xyz"))

    def observations(self, data: MeasurementSet) -> Array:
        return data.observations  # the file's one column, mm

    def register(self, em: ErrorModel, data: MeasurementSet, nominal_mm: Array | None = None) -> Registration:
        return Registration(np.eye(3), np.zeros(3))  # a length has no instrument frame

    def initial_instrument(self, em: ErrorModel, data: MeasurementSet, registration: Registration) -> Array:
        """Trilateration on the nominal arm: 2 p.c - |c|^2 = |p|^2 - L^2, linear in (c, |c|^2)."""
        p = em.positions_mm(np.zeros(em.n_parameters), data.q_rad)
        a = np.hstack([2.0 * p, -np.ones((len(p), 1))])
        b = np.sum(p**2, axis=1) - self.observations(data)[:, 0] ** 2
        return np.linalg.lstsq(a, b, rcond=None)[0][:3]

    def _lengths(self, em: ErrorModel, x: Array, pivot: Array, q_rad: Array, payload: Any,
                 columns: Any) -> tuple[Array, Array, Array]:
        positions, jac = em.evaluate(x, q_rad, payload_kg=payload)
        if columns is not None:
            jac = jac[:, :, np.asarray(columns, dtype=int)]
        d = positions - pivot
        length = np.linalg.norm(d, axis=1)
        u = d / length[:, None]
        return length[:, None], np.einsum("ni,nip->np", u, jac)[:, None, :], -u[:, None, :]

    def linearize(self, em: ErrorModel, x: Array, instrument: Array, registration: Registration,
                  data: MeasurementSet, columns: Any = None) -> Linearization:
        length, arm, inst = self._lengths(em, x, instrument, data.q_rad, data.payload_kg, columns)
        return Linearization(length, length - self.observations(data), arm, inst)

    def design_jacobian(self, em: ErrorModel, q_rad: Array, columns: Any = None) -> Array:
        return self._lengths(em, np.zeros(em.n_parameters), self.design_pivot_mm, q_rad, None, columns)[1]

    def design_instrument_jacobian(self, em: ErrorModel, q_rad: Array) -> Array:
        return self._lengths(em, np.zeros(em.n_parameters), self.design_pivot_mm, q_rad, None, None)[2]

    def structural_eliminations(self, em: ErrorModel, axis_tolerance_mm: float) -> list[Elimination]:
        """A point's, and every rigid motion of the arm: frame 0's six errors, and the kept errors
        that carry the two of them the chain's rules move out of frame 0 (along and about the
        first joint's axis)."""
        point = analytical_elimination(em, PointMeasurement(), axis_tolerance_mm)
        rule = ("length to a fixed pivot: the base's translations move the tool point as the pivot's "
                "do, its rotations about the pivot not at all")
        base = [f"frame0.{kind}_{axis}" for kind in ("trans", "rot") for axis in "xyz"]
        base += [name for e in point.eliminated if e.parameter.startswith("frame0.")
                 for name, _ in e.absorbed_by if name in point.names]
        tool = PointMeasurement().structural_eliminations(em, axis_tolerance_mm)
        return [Elimination(name, rule) for name in base] + tool

    def record_positions(self, result: Any, data: MeasurementSet,
                         nominal_mm: Array | None = None) -> RecordPositions:
        """The calibrated tool point, the point at the measured length along its line to the pivot,
        and the nominal arm's tool point."""
        em = result.error_model
        calibrated = result.predict_mm(data.q_rad)
        d = calibrated - result.instrument
        measured = result.instrument + d / np.linalg.norm(d, axis=1)[:, None] * self.observations(data)
        return RecordPositions(measured, calibrated, em.positions_mm(np.zeros(em.n_parameters), data.q_rad))



@pytest.fixture(scope="module")
def ballbar():
    """The one registry line, undone after the module (the package's registry is left as it was)."""
    MEASUREMENT_MODELS[BallbarMeasurement.kind] = BallbarMeasurement
    yield BallbarMeasurement
    del MEASUREMENT_MODELS[BallbarMeasurement.kind]


def _true_errors(em: ErrorModel) -> Array:
    """The true arm's errors: frames 0 and 1 hold none (what a length cannot tell from the pivot's place)."""
    true_x = random_errors(em, np.random.default_rng(7))
    true_x[:12] = 0.0
    return true_x


def _simulate(em: ErrorModel, n: int, seed: int) -> tuple[Array, Array, Array]:
    """Joint angles, true lengths (mm) and measured ones (noise NOISE_MM) of ``n`` poses."""
    rng = np.random.default_rng([seed, 20])
    q = rng.uniform(em.lower_rad, em.upper_rad, size=(n, em.n_joints))
    true_length = np.linalg.norm(em.positions_mm(_true_errors(em), q) - TRUE_PIVOT_MM, axis=1)
    return q, true_length, true_length + rng.normal(0.0, NOISE_MM, n)


def _write(path, q: Array, lengths: Array) -> None:
    n = q.shape[1]
    rows = [",".join([f"q{i + 1}" for i in range(n)] + ["length"])]
    rows += [",".join(repr(float(v)) for v in (*qi, li)) for qi, li in zip(q, lengths)]
    path.write_text("\n".join(rows) + "\n")


def _rms(values: Array) -> float:
    return float(np.sqrt(np.mean(values**2)))


@pytest.fixture(scope="module")
def command_line_run(ballbar, tmp_path_factory):
    """``ta40-calib calibrate`` (in-process) on a CSV of the ballbar's columns, and held-out lengths."""
    from identification.cli import main

    em = ErrorModel(load_robot())
    tmp = tmp_path_factory.mktemp("ballbar")
    q, _, measured = _simulate(em, 300, seed=0)
    _write(tmp / "ballbar.csv", q, measured)
    q_held, _, measured_held = _simulate(em, 200, seed=1)
    _write(tmp / "heldout.csv", q_held, measured_held)
    assert main(["calibrate", str(tmp / "ballbar.csv"), "--out", str(tmp / "cal"), "--model",
                 "geometric"]) == 0
    return em, tmp


def test_the_command_lines_measurement_kinds_are_the_registry_s():
    """cli/args.py spells the kinds out (its parser loads no numpy); they are the registry's."""
    assert set(MEASUREMENT_KINDS) == set(MEASUREMENT_MODELS) - {BallbarMeasurement.kind}


def test_every_registered_instrument_is_registered_under_its_own_kind():
    """The registry names a built-in instrument's kind and class apart (it imports the class on
    first look-up): each key is the kind its class states."""
    assert all(MEASUREMENT_MODELS[kind].kind == kind for kind in list(MEASUREMENT_MODELS))


def test_a_ballbar_s_rules_agree_with_the_numerical_rank(ballbar):
    em = ErrorModel(load_robot())
    rules = analytical_elimination(em, ballbar())
    numeric = numerical_elimination(em, ballbar(), n_poses=200, seed=0)
    assert rules.count == numeric.count == analytical_elimination(em, "point").count - 6
    assert not any(name.startswith("frame0.") for name in rules.names)


def test_a_ballbar_file_is_a_measurement_set_of_its_own_column(ballbar, tmp_path):
    """The package's measurement set holds a kind it has never heard of: joints, one observation
    column named by the ballbar, its file's lines; no tool point; written back as it was read."""
    em = ErrorModel(load_robot())
    q, _, measured = _simulate(em, 20, seed=2)
    _write(tmp_path / "ballbar.csv", q, measured)
    data = read_measurements(tmp_path / "ballbar.csv", em.n_joints, length_unit="cm")
    assert data.kind == "ballbar" and data.columns == ("length",) and data.lines == tuple(range(2, 22))
    np.testing.assert_allclose(data.observations[:, 0], 10.0 * measured, rtol=1e-15)  # cm, read as mm
    assert np.isnan(data.positions_mm).all() and data.orientations_xyzw is None and data.readings is not None
    assert data.subset([3, 4]).observations.tolist() == data.observations[3:5].tolist()
    write_measurements(tmp_path / "back.csv", data)
    back = read_measurements(tmp_path / "back.csv", em.n_joints)
    assert back.columns == data.columns and back.observations.tolist() == data.observations.tolist()
    with pytest.raises(DataFileError, match=r"ballbar observations must be \(20, 1\) values \(length\)"):
        MeasurementSet(q, np.zeros((20, 2)), "two.csv", kind="ballbar")


def test_calibrating_ballbar_lengths_on_the_command_line_recovers_the_true_arm(command_line_run):
    """The calibrated tool points are the true arm's to the noise's order (0.01 mm), the nominal
    arm's are millimetres off; the pivot is the true one within its stated uncertainty."""
    em, tmp = command_line_run
    report = json.loads((tmp / "cal" / "report.json").read_text())
    assert report["measurement"]["kind"] == "ballbar" and report["n_poses"] == 300
    assert 0.7 * NOISE_MM < report["sigma"] < 1.3 * NOISE_MM and report["sigma_unit"] == "mm"
    pivot = report["instrument_estimates"]
    for axis, truth in zip("xyz", TRUE_PIVOT_MM):
        estimate = pivot[f"pivot.position_{axis}"]
        assert abs(estimate["value"] - truth) < 4.0 * estimate["std"], (axis, estimate)

    q = _simulate(em, 200, seed=1)[0]
    truth = em.positions_mm(_true_errors(em), q)
    model = CalibratedModel.load(tmp / "cal")
    calibrated = np.linalg.norm(model.positions_mm(q) - truth, axis=1)
    nominal = np.linalg.norm(em.positions_mm(np.zeros(em.n_parameters), q) - truth, axis=1)
    stated = _rms(model.position_std_mm(q))
    assert _rms(calibrated) < 3.0 * stated, (_rms(calibrated), stated)
    assert _rms(calibrated) < 0.002 * _rms(nominal), (_rms(calibrated), _rms(nominal))


def test_validate_on_the_command_line_scores_held_out_ballbar_lengths(command_line_run, capsys):
    """Held-out lengths: the calibration's error is the noise's, the nominal arm's (its pivot fitted
    to them) hundreds of times larger."""
    from identification.cli import main

    _, tmp = command_line_run
    capsys.readouterr()
    assert main(["validate", str(tmp / "cal"), str(tmp / "heldout.csv"), "--json"]) == 0
    check = json.loads(capsys.readouterr().out)
    assert check["measurement"] == "ballbar" and check["unit"] == "mm" and check["n_readings"] == 200
    after, before = check["after"]["rms_mm"], check["before"]["rms_mm"]
    assert after < 1.3 * NOISE_MM and before > 100 * after, (after, before)


def test_predict_and_report_on_the_command_line_take_a_ballbar_calibration(command_line_run):
    """predict gives the calibrated tool points, whose distances to the calibrated pivot are the true
    lengths; report writes the page, naming the instrument."""
    from identification.cli import main

    em, tmp = command_line_run
    q, true_length, _ = _simulate(em, 200, seed=1)
    (tmp / "poses.csv").write_text("\n".join(
        [",".join(f"q{i + 1}" for i in range(em.n_joints))]
        + [",".join(repr(float(v)) for v in row) for row in q[:20]]) + "\n")
    assert main(["predict", str(tmp / "cal"), str(tmp / "poses.csv"), "--out", str(tmp / "p.csv")]) == 0
    table = np.loadtxt(tmp / "p.csv", delimiter=",", comments="#", skiprows=2)
    estimates = json.loads((tmp / "cal" / "report.json").read_text())["instrument_estimates"]
    pivot = [estimate["value"] for estimate in estimates.values()]
    lengths = np.linalg.norm(table[:, em.n_joints:em.n_joints + 3] - pivot, axis=1)
    assert _rms(lengths - true_length[:20]) < 0.5 * NOISE_MM

    assert main(["report", str(tmp / "cal")]) == 0
    page = tmp / "cal" / "report" / "report.html"
    assert page.exists() and "ballbar" in page.read_text(encoding="utf-8")


def test_a_ballbar_calibrates_and_validates_through_the_python_api(ballbar, tmp_path):
    """The API's path: calibrate_measurements on the set read, the record, validate on held-out
    lengths, and the fit's predicted lengths at held-out poses, within the noise."""
    robot = load_robot()
    em = ErrorModel(robot)
    q, _, measured = _simulate(em, 300, seed=0)
    _write(tmp_path / "ballbar.csv", q, measured)
    data = read_measurements(tmp_path / "ballbar.csv", em.n_joints)
    calibration = calibrate_measurements(robot, data, model="geometric", reject_outliers=False)
    result = calibration.result
    pivot = np.array([v for v, _ in result.instrument_estimates.values()])
    std = np.array([s for _, s in result.instrument_estimates.values()])
    assert np.all(np.abs(pivot - TRUE_PIVOT_MM) < 4.0 * std + 1e-6), (pivot, std)
    assert 0.7 * NOISE_MM < result.sigma_mm < 1.3 * NOISE_MM

    out = CalibrationRecord.from_calibration(robot, calibration).write(tmp_path / "cal")
    assert read_calibration(out).measurement.kind == "ballbar"
    q_held, true_held, measured_held = _simulate(em, 200, seed=1)
    held = MeasurementSet(q_held, measured_held[:, None], "heldout", kind="ballbar")
    check = validate(out, held)
    assert check.measurement == "ballbar" and check.unit == "mm"
    assert check.after["rms_mm"] < 1.5 * NOISE_MM < check.before["rms_mm"]
    error = _rms(result.predict_observations(held)[:, 0] - true_held)
    assert error < 0.5 * NOISE_MM, error  # the fit's prediction error: ~ noise sqrt(p / N)
    assert write_report(out).exists()
