"""ISO 9283-style pose accuracy and repeatability, before and after calibration.

Test poses (ISO 9283:1998, 6.8): in a cube inside the workspace, the diagonal plane
through corners C1, C2, C7, C8 (here (-,-,-), (+,+,-), (+,+,+), (-,-,+) of an
axis-aligned cube in the robot's base frame); P1 is the cube's centre, P2..P5 lie on the
plane's diagonals at 10% of the diagonal's length from its corners: P = C + 0.1 (C' - C),
C' the opposite corner. The cube (:func:`largest_cube`) is the largest, about a centre,
whose 8 corners and 5 test points the nominal arm reaches within its joint limits.

Characteristics (ISO 9283, 7.2.1 and 7.2.2) of n attained positions x_i of one commanded
position x_c:

* pose accuracy AP = |x_bar - x_c|, x_bar the mean attained position;
* pose repeatability RP = l_bar + 3 S_l, l_i = |x_i - x_bar|, l_bar their mean and
  S_l = sqrt(sum (l_i - l_bar)^2 / (n - 1)).

Before calibration the commands are the nominal inverse kinematics of the registered
nominal arm; after, the compensated commands (:mod:`identification.compensation`). The
attained positions come from a user's repeated measurements (``cycle`` column) or from a
simulated true arm with repeated-measurement noise.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import CalibrationError, InputShapeError

from .compensation import Compensation, Predictor, StartTable, compensate, joint_space_starts, reachable
from .data import DataFileError, MeasurementSet
from .estimation import Registration
from .kinematic_errors import ErrorModel

if TYPE_CHECKING:
    from .record import CalibrationRecord

__all__ = ["PoseCharacteristics", "Cube", "cube_test_points", "pose_characteristics", "largest_cube",
           "Iso9283", "simulated_iso9283", "predicted_iso9283", "Truth", "read_truth", "MeasuredPose",
           "measured_iso9283", "RepeatedMeasurements", "read_repeated_measurements"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class PoseCharacteristics:
    ap_mm: float
    rp_mm: float
    n_cycles: int


def pose_characteristics(attained_mm: Array, commanded_mm: Array) -> PoseCharacteristics:
    """AP and RP of ``attained_mm`` (n, 3) for one ``commanded_mm`` (3,) (module docstring).

    Args:
        attained_mm: Attained positions (n >= 2, 3), mm, one per cycle.
        commanded_mm: The commanded position (3,), mm.

    Returns:
        Pose accuracy AP and repeatability RP (mm), and the number of cycles.
    """
    attained = np.asarray(attained_mm, float)
    if attained.ndim != 2 or attained.shape[1] != 3 or len(attained) < 2:
        raise InputShapeError("attained positions (at least 2 cycles)", "(n >= 2, 3)", attained.shape)
    mean = attained.mean(axis=0)
    distances = np.linalg.norm(attained - mean, axis=1)
    spread = float(np.sqrt(np.sum((distances - distances.mean()) ** 2) / (len(distances) - 1)))
    return PoseCharacteristics(float(np.linalg.norm(mean - np.asarray(commanded_mm, float))),
                               float(distances.mean() + 3.0 * spread), len(attained))


@dataclass(frozen=True)
class Cube:
    centre_mm: Array
    side_mm: float


def cube_test_points(cube: Cube) -> Array:
    """P1..P5 (5, 3), in the cube's frame (the robot's base frame), mm."""
    h = cube.side_mm / 2.0
    c = cube.centre_mm
    corners = c + h * np.array([[-1, -1, -1], [1, 1, -1], [1, 1, 1], [-1, -1, 1]], float)
    opposite = corners[[2, 3, 0, 1]]
    return np.vstack([c[None], corners + 0.1 * (opposite - corners)])


def _cube_points(cube: Cube) -> Array:
    h = cube.side_mm / 2.0
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    return np.vstack([cube.centre_mm + h * signs, cube_test_points(cube)])


def largest_cube(nominal: Predictor, lower_rad: Array, upper_rad: Array, centre_mm: Array,
                 largest_side_mm: float, steps: int = 7) -> Cube:
    """The largest cube about ``centre_mm`` (base frame; ``nominal`` predicts in it) whose
    corners and test points the arm reaches: bisection on the side, ``steps`` halvings."""
    table = StartTable(nominal, joint_space_starts(lower_rad, upper_rad))  # one for every side tried

    def fits(side: float) -> bool:
        points = _cube_points(Cube(np.asarray(centre_mm, float), side))
        return bool(reachable(nominal, points, lower_rad, upper_rad, table, tries=3, all_or_none=True).all())

    if not fits(0.0):
        raise CalibrationError(f"the cube centre {np.round(centre_mm, 1).tolist()} mm is out of the "
                               "arm's reach")
    low, high = 0.0, float(largest_side_mm)
    for _ in range(steps):
        middle = (low + high) / 2
        low, high = (middle, high) if fits(middle) else (low, middle)
    return Cube(np.asarray(centre_mm, float), low)


@dataclass(frozen=True)
class Iso9283:
    """AP and RP at P1..P5 before (nominal commands) and after (compensated) calibration."""

    cube: Cube
    targets_mm: Array
    """P1..P5 in the instrument frame."""
    before: tuple[PoseCharacteristics, ...]
    after: tuple[PoseCharacteristics, ...]
    commands: Compensation
    """The joint commands: nominal (before) and compensated (after)."""


def simulated_iso9283(calibrated: Predictor, nominal: Predictor, true_arm: Callable[[Array], Array],
                      registration: Registration, cube: Cube, lower_rad: Array, upper_rad: Array,
                      cycles: int = 30, repeatability_mm: float = 0.02, seed: int = 0) -> Iso9283:
    """ISO 9283 on a simulated true arm: ``true_arm`` maps (N, n) commands to instrument-frame
    positions (mm); each cycle adds normal noise of ``repeatability_mm`` per coordinate."""
    targets = registration.apply(cube_test_points(cube))
    commands = compensate(calibrated, nominal, targets, lower_rad, upper_rad)
    if not commands.reachable.all() or not np.isfinite(commands.nominal_q_rad).all():
        raise CalibrationError("a test point of the cube is out of reach: give a smaller cube")
    rng = np.random.default_rng(seed)
    results = []
    for q_set in (commands.nominal_q_rad, commands.q_rad):
        reached = true_arm(q_set)
        results.append(tuple(
            pose_characteristics(reached[j] + rng.normal(0.0, repeatability_mm, (cycles, 3)), targets[j])
            for j in range(len(targets))))
    return Iso9283(cube, targets, results[0], results[1], commands)


@dataclass(frozen=True)
class MeasuredPose:
    """One commanded configuration measured over cycles: AP against each model's position."""

    q_rad: Array
    before: PoseCharacteristics
    """Commanded position: the registered nominal arm's at ``q_rad``."""
    after: PoseCharacteristics
    """Commanded position: the calibrated arm's at ``q_rad``."""


def measured_iso9283(calibrated: Predictor, nominal: Predictor, q_rad: Array, measured_mm: Array,
                     cycles: NDArray[np.generic]) -> tuple[MeasuredPose, ...]:
    """AP and RP from repeated measurements: rows with the same joint values are one pose,
    numbered in the order of their first row (``cycles`` numbers its repetitions; at least 2
    each). The commanded position of a pose is where each model puts the tool at those joint
    values: the nominal model's (before) or the calibrated model's (after), so AP after is
    the compensated command's accuracy."""
    q = np.asarray(q_rad, float)
    _, first, groups = np.unique(q, axis=0, return_index=True, return_inverse=True)
    groups = groups.ravel()
    out = []
    for k in np.argsort(first):
        rows = np.flatnonzero(groups == k)
        if len(np.unique(np.asarray(cycles)[rows])) < 2:
            raise CalibrationError(f"the pose of data row {rows[0] + 1} is measured in one cycle only: "
                                   "ISO 9283 needs repeated cycles of each pose")
        key, attained = q[rows[0]], measured_mm[rows]
        out.append(MeasuredPose(key, pose_characteristics(attained, nominal(key)[0]),
                                pose_characteristics(attained, calibrated(key)[0])))
    return tuple(out)


MEASUREMENT_COLUMNS = ("x", "y", "z", "cycle")
"""The columns of a repeated-measurements file after q1..qn."""

MAX_CYCLE = 1e6
"""Cycle numbers are small whole numbers (beyond: a glitch, such as 1e308)."""


@dataclass(frozen=True)
class RepeatedMeasurements:
    """A ``--measurements`` file, checked: each row's joints, attained position and cycle."""

    data: MeasurementSet
    """Joints (rad) and attained positions (mm, instrument frame), with the file's lines."""
    cycles: NDArray[np.int64]
    warnings: tuple[str, ...]
    """What the checks of ``calibrate`` warn of (joints slightly beyond a limit, duplicates)."""


def read_repeated_measurements(path: str, em: ErrorModel, strict: bool = False, angle_unit: str = "rad",
                               length_unit: str = "mm") -> RepeatedMeasurements:
    """Read and check repeated measurements (header q1..qn,x,y,z,cycle, in ``angle_unit`` and
    ``length_unit``): joints absurdly beyond the limits, then every command's input checks
    (:func:`identification.checks.check_input`: ranges, units, glitches, another robot,
    degrees), and cycles that are whole numbers, each (pose, cycle) once. A refusal is a
    :class:`DataFileError` naming the file, line and column."""
    from .checks import check_input
    from .data import LENGTH_UNITS, joint_factors, read_columns

    n = em.n_joints
    values, lines = read_columns(path, [f"q{j + 1}" for j in range(n)] + list(MEASUREMENT_COLUMNS),
                                 "repeated measurements")
    data = MeasurementSet(values[:, :n] * joint_factors(em.joint_types, angle_unit, length_unit),
                          values[:, n:n + 3] * LENGTH_UNITS[length_unit], str(path), lines)
    _check_joints_within_reason(em, data, glitches_only=True)  # first: it would fail the units test
    warnings = check_input(em, data, strict)
    _check_joints_within_reason(em, data, glitches_only=False)
    return RepeatedMeasurements(data, _cycles(data, values[:, -1]), tuple(warnings))


def _check_joints_within_reason(em: ErrorModel, data: MeasurementSet, glitches_only: bool) -> None:
    """Refuse a joint value beyond its limit by more than the margin ``calibrate`` gives
    round-off and degrees (5% of the larger limit + 0.05 rad): no measured arm was there.
    ``glitches_only``: only when such rows are few (a quarter at most), as a glitch is; many
    are a unit, which :func:`identification.checks.check_input` names first."""
    reach = np.maximum(np.abs(em.lower_rad), np.abs(em.upper_rad))
    margin = 0.05 * reach + 0.05
    beyond = np.argwhere((data.q_rad < em.lower_rad - margin) | (data.q_rad > em.upper_rad + margin))
    if not beyond.size or (glitches_only and len(np.unique(beyond[:, 0])) > 0.25 * len(data)):
        return
    row, j = (int(v) for v in beyond[0])
    raise DataFileError(data.source, f"joint value {data.q_rad[row, j]:.6g} is beyond the joint's limits "
                        f"({em.lower_rad[j]:.6g}..{em.upper_rad[j]:.6g}) by more than any measured arm "
                        "could be: a glitch or a typo", line=data.lines[row], column=f"q{j + 1}")


def _cycles(data: MeasurementSet, cycle: Array) -> NDArray[np.int64]:
    """The cycle numbers as integers: refuse one that is not a whole number, or a (pose, cycle)
    pair measured twice, naming the line(s)."""
    bad = np.flatnonzero((cycle != np.round(cycle)) | (np.abs(cycle) > MAX_CYCLE))
    if len(bad):
        row = int(bad[0])
        raise DataFileError(data.source, f"cycle {cycle[row]:.6g} is not a whole number up to "
                            f"{MAX_CYCLE:g}: a cycle counts the repetitions of a pose (1, 2, 3, ...)",
                            line=data.lines[row], column="cycle")
    keys = np.hstack([data.q_rad, cycle[:, None]])
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    again = np.flatnonzero(first[inverse.ravel()] != np.arange(len(keys)))
    if len(again):
        row, earlier = int(again[0]), int(first[inverse.ravel()[again[0]]])
        raise DataFileError(data.source, f"cycle {int(cycle[row])} of this pose is measured twice, first "
                            f"at line {data.lines[earlier]}: each (pose, cycle) once", line=data.lines[row],
                            column="cycle")
    return cycle.astype(np.int64)


@dataclass(frozen=True)
class PredictedPose:
    """ISO 9283 test pose of a calibration record, predicted from the record alone."""

    name: str
    target_mm: Array
    """Instrument frame."""
    ap_before_mm: float
    """Where the calibrated model puts the nominal command: its miss of the target."""
    ap_after_mm: float
    """The compensated command's expected error (Cramer-Rao RMS from the identified covariance)."""


def predicted_iso9283(record: CalibrationRecord, steps: int = 4) -> tuple[Cube, tuple[PredictedPose, ...]]:
    """P1..P5 of the largest reachable cube at 55% of the reach along the base x axis, and
    the AP a calibration record predicts there before and after (no repeatability: that
    needs repeated measurements). The calibrated arm is the complete model (model.json:
    geometric errors and joint terms), as ``predict`` and ``compensate`` use it. The answer
    is kept with the record (:meth:`~identification.record.CalibrationRecord.answer`)."""
    return record.answer(f"iso9283 {steps}", lambda: _predicted_iso9283(record, steps))


def _predicted_iso9283(record: CalibrationRecord, steps: int) -> tuple[Cube, tuple[PredictedPose, ...]]:
    from .compensation import PinocchioPredictor, record_predictor

    nominal_robot = record.nominal_robot()
    em = ErrorModel(nominal_robot)
    registration = record.registration.transform()
    calibrated = record_predictor(record)
    nominal = PinocchioPredictor(nominal_robot, registration)
    cube = _report_cube(record.nominal_urdf, record.robot.tool_frame, steps)
    targets = registration.apply(cube_test_points(cube))
    commands = compensate(calibrated, nominal, targets, em.lower_rad, em.upper_rad)
    expected = _expected_error_mm(record, commands.q_rad)
    poses = []
    for j, target in enumerate(targets):
        miss = np.linalg.norm(calibrated(commands.nominal_q_rad[j])[0] - target)
        poses.append(PredictedPose(f"P{j + 1}", target, float(miss), float(expected[j])))
    return cube, tuple(poses)


@functools.lru_cache(maxsize=4)
def _report_cube(nominal_urdf: str, tool_frame: str, steps: int) -> Cube:
    """The report's test cube: the largest about 55% of the reach along the base x axis. It
    depends on the nominal arm alone, so the reports of one robot share it."""
    from ta40_pin.robot import Robot

    from .compensation import PinocchioPredictor

    nominal_robot = Robot.from_urdf(nominal_urdf, tool_frame)  # read before by the record: valid
    em = ErrorModel(nominal_robot)
    return largest_cube(PinocchioPredictor(nominal_robot), em.lower_rad, em.upper_rad,
                        np.array([0.55 * em.reach_mm, 0.0, 0.0]), em.reach_mm, steps)


def _expected_error_mm(record: CalibrationRecord, q_rad: Array) -> Array:
    """Cramer-Rao RMS position error (N,) mm of the calibrated arm at ``q_rad``: the complete
    model's (model.json's covariance), or for a record without model.json the covariance
    rebuilt from poses.csv (a geometric fit)."""
    from .calibrated_model import record_model

    model = record_model(record)
    if model is not None:
        return model.position_std_mm(q_rad)
    from .accuracy import record_covariance

    em, covariance, columns, x = record_covariance(record)
    jac = em.jacobian(x, q_rad, columns=columns)
    return np.asarray(np.sqrt(np.einsum("nip,pq,niq->n", jac, covariance, jac)))


@dataclass(frozen=True)
class Truth:
    """A simulated true arm (``ta40-calib simulate``'s truth.json): errors and instrument."""

    true_x: Array
    """Every geometric error, in the nominal error model's layout (mm, rad)."""
    instrument: Registration
    """True instrument <- base."""
    compliance_rad_per_nm: Array | None = None
    """Per chain joint, when the true arm sags under gravity (lumped unit masses)."""
    harmonics_rad: Array | None = None
    """Its joints' transmission harmonics (sin q, cos q, sin 2q, cos 2q per revolute joint by default)."""
    sag: str = "lumped"
    """How it sags (:data:`identification.simulation.SAGS`)."""
    harmonic_orders: tuple[int, ...] = (1, 2)

    def positions_mm(self, em: ErrorModel, q_rad: Array) -> Array:
        """Where the true arm puts the tool at commanded ``q_rad`` (N, n): instrument frame, mm."""
        from .simulation import true_joint_angles

        q_true = true_joint_angles(em, q_rad, self.compliance_rad_per_nm, self.harmonics_rad, self.sag,
                                   self.harmonic_orders)
        return self.instrument.apply(em.positions_mm(self.true_x, q_true))


NOMINAL_TOLERANCE_MM = 1e-3
"""Two nominal arms are the same robot when their tools agree to this at random configurations."""


def read_truth(path: str, record: CalibrationRecord) -> Truth:
    """The true arm of truth.json at ``path``, refused unless it is of the record's robot: the
    same joints (count and names) and the same nominal arm (tool positions within
    :data:`NOMINAL_TOLERANCE_MM` at random configurations), as ``validate`` refuses
    held-out data of another robot. A planes calibration is refused: its frame is its
    planes', in which the truth's arm is not known."""
    from .simulation import not_a_truth
    from .simulation import read_truth as read_truth_file
    from .workflow import load_robot

    if record.measurement.kind == "planes":
        raise CalibrationError(
            f"{path}: a planes calibration places the arm in its planes' frame, which the touches fix and "
            "a simulated truth does not share (the planes take up the base's errors): test it with "
            "--measurements, repeated measurements in that frame")
    truth = read_truth_file(path)
    try:  # its arm too: a URDF without the tool frame is no truth of simulate either
        truth_robot = load_robot(truth.urdf, truth.tool_frame)
        em = ErrorModel(record.nominal_robot())
        _check_same_robot(path, ErrorModel(truth_robot), em)
        true_x = truth.errors_of(em.names)
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise not_a_truth(path, err) from err
    return Truth(true_x, truth.instrument, truth.compliance_rad_per_nm, truth.harmonics_rad, truth.sag,
                 truth.harmonic_orders)


def _check_same_robot(path: str, truth: ErrorModel, calibration: ErrorModel) -> None:
    """Refuse a truth of another robot than the calibration's (:func:`read_truth`)."""
    of_another = "it is the truth of another robot than the calibration's"
    if truth.n_joints != calibration.n_joints or truth.joint_names != calibration.joint_names:
        raise CalibrationError(
            f"{path}: {of_another}: its arm {truth.robot.source} has {truth.n_joints} joints "
            f"({', '.join(truth.joint_names)}), the calibration's {calibration.n_joints} "
            f"({', '.join(calibration.joint_names)})")
    q = calibration.random_configurations(20, seed=0)
    zeros = np.zeros(calibration.n_parameters)
    difference_mm = float(np.max(np.linalg.norm(
        truth.positions_mm(zeros, q) - calibration.positions_mm(zeros, q), axis=1)))
    if difference_mm > NOMINAL_TOLERANCE_MM:
        raise CalibrationError(
            f"{path}: {of_another}: its nominal arm {truth.robot.source} puts the tool up to "
            f"{difference_mm:.4g} mm from the calibration's nominal.urdf at the same joints")
