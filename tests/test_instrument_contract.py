"""An instrument is one file plus one registry line: a new kind, defined here alone, runs
through calibrate, validate, predict and report without a change to the package.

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

from typing import Any, ClassVar

import numpy as np
import pytest

from identification.cli.args import MEASUREMENT_KINDS
from identification.data import MeasurementSet, read_measurements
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
        assert data.readings is not None
        return data.readings

    def register(self, em: ErrorModel, data: MeasurementSet) -> Registration:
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

    def record_positions(self, result: Any, data: MeasurementSet) -> RecordPositions:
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


def _simulate(em: ErrorModel, n: int, seed: int) -> tuple[Array, Array, Array]:
    """Joint angles, true lengths (mm) and measured ones (noise NOISE_MM) of ``n`` poses."""
    rng = np.random.default_rng([seed, 20])
    true_x = random_errors(em, np.random.default_rng(7))
    true_x[:12] = 0.0  # frames 0 and 1: what a length cannot tell from the pivot's place
    q = rng.uniform(em.lower_rad, em.upper_rad, size=(n, em.n_joints))
    true_length = np.linalg.norm(em.positions_mm(true_x, q) - TRUE_PIVOT_MM, axis=1)
    return q, true_length, true_length + rng.normal(0.0, NOISE_MM, n)


def _write(path, q: Array, lengths: Array) -> None:
    n = q.shape[1]
    rows = [",".join([f"q{i + 1}" for i in range(n)] + ["length"])]
    rows += [",".join(repr(float(v)) for v in (*qi, li)) for qi, li in zip(q, lengths)]
    path.write_text("\n".join(rows) + "\n")


def test_the_command_lines_measurement_kinds_are_the_registry_s():
    """cli/args.py spells the kinds out (its parser loads no numpy); they are the registry's."""
    assert set(MEASUREMENT_KINDS) == set(MEASUREMENT_MODELS) - {BallbarMeasurement.kind}


def test_a_ballbar_s_rules_agree_with_the_numerical_rank(ballbar):
    em = ErrorModel(load_robot())
    rules = analytical_elimination(em, ballbar())
    numeric = numerical_elimination(em, ballbar(), n_poses=200, seed=0)
    assert rules.count == numeric.count == analytical_elimination(em, "point").count - 6
    assert not any(name.startswith("frame0.") for name in rules.names)


def test_a_ballbar_defined_here_calibrates_validates_predicts_and_reports(ballbar, tmp_path):
    """Calibrate from a CSV of its own columns, then validate on held-out lengths, predict the
    tool points and write the report: the pivot and the held-out lengths match the truth."""
    from identification.cli import main

    robot = load_robot()
    em = ErrorModel(robot)
    q, _, measured = _simulate(em, 300, seed=0)
    _write(tmp_path / "ballbar.csv", q, measured)
    data = read_measurements(tmp_path / "ballbar.csv", em.n_joints)
    assert data.measurement_kind == "ballbar" and data.readings is not None
    np.testing.assert_allclose(data.readings[:, 0], measured, rtol=0, atol=1e-9)

    calibration = calibrate_measurements(robot, data, model="geometric", reject_outliers=False)
    result = calibration.result
    pivot = np.array([v for v, _ in result.instrument_estimates.values()])
    std = np.array([s for _, s in result.instrument_estimates.values()])
    assert np.all(np.abs(pivot - TRUE_PIVOT_MM) < 4.0 * std + 1e-6), (pivot, std)
    assert 0.7 * NOISE_MM < result.sigma_mm < 1.3 * NOISE_MM

    record = CalibrationRecord.from_calibration(robot, calibration)
    out = record.write(tmp_path / "cal")
    assert read_calibration(out).measurement.kind == "ballbar"

    q_held, true_held, measured_held = _simulate(em, 200, seed=1)
    _write(tmp_path / "heldout.csv", q_held, measured_held)
    check = validate(out, read_measurements(tmp_path / "heldout.csv", em.n_joints))
    assert check.measurement == "ballbar" and check.unit == "mm"
    assert check.after["rms_mm"] < 1.5 * NOISE_MM < check.before["rms_mm"]

    predicted_length = result.predict_observations(MeasurementSet(q_held, measured_held[:, None],
                                                                  kind="ballbar"))[:, 0]
    error = np.sqrt(np.mean((predicted_length - true_held) ** 2))
    assert error < 0.5 * NOISE_MM, error  # the fit's prediction error: ~ noise sqrt(p / N)

    (tmp_path / "poses.csv").write_text("\n".join(
        [",".join(f"q{i + 1}" for i in range(em.n_joints))]
        + [",".join(repr(float(v)) for v in row) for row in q_held[:20]]) + "\n")
    assert main(["predict", str(out), str(tmp_path / "poses.csv"), "--out", str(tmp_path / "p.csv")]) == 0
    table = np.loadtxt(tmp_path / "p.csv", delimiter=",", comments="#", skiprows=2)
    lengths = np.linalg.norm(table[:, em.n_joints:em.n_joints + 3] - pivot, axis=1)
    assert np.sqrt(np.mean((lengths - true_held[:20]) ** 2)) < 0.5 * NOISE_MM

    page = write_report(out)
    assert page.exists() and "ballbar" in page.read_text(encoding="utf-8")
