"""Checks before and after a fit: data in other units, glitches, another robot's data,
estimates no real arm could have. Each refusal is one line that names the cause and the
option that fixes it.

Before fitting (:func:`check_measurements`), in this order:

1. positions beyond 10 km, or identical in every row; joint values identical in every
   row (the arm never moved);
2. glitch rows: a few rows farther from the median measured point than twice the arm's
   diameter (4 x its reach) cannot be the arm: the rows are named;
3. a revolute joint column with more than a quarter of its values clearly beyond the
   joint's limits, all of which fall within them once read as degrees: degrees;
4. units: the nominal model registered on the measured points as a *similarity*
   (rotation, translation and scale; Umeyama 1991). The arm's own errors change the
   best-fit scale by a fraction of a percent; a scale off by more than 5% is another
   unit. The refusal names the factor found and the ``--length-unit`` that reads it
   (m, dm, cm, in), or says no unit matches. Between 0.5% and 5% it warns: the fit
   would absorb such a scale (an instrument's scale error and a longer arm look the
   same), so the user should know;
5. another robot: the rigidly registered nominal model misses the points by more than
   twice the largest plausible error of a real arm (5% of its reach): the data may
   belong to another robot (``--urdf``) or another tool frame. ``force`` accepts;
6. warnings: joint values beyond the limits (``strict`` refuses), duplicated rows.

Before all of these, every number is inside a stated range (:func:`check_ranges`), so that
no 1e308 reaches LAPACK or OpenCV (where it hung or crashed): a revolute joint within
``MAX_JOINT_RAD``, a prismatic one within ``MAX_POSITION_MM``, positions and reflector
readings within ``MAX_POSITION_MM``, pixels within ``MAX_PIXEL``, plane ids below
``MAX_PLANE_ID``, payloads below ``MAX_PAYLOAD_KG``.

Every command that reads joints or positions from a file checks them through one function,
:func:`check_input`: a measurement file as above (``calibrate``, ``validate``, ``axes``,
``iso9283 --measurements``); a table of joints (``predict``, ``accuracy``, ``rehearse``):
the ranges, degrees and the joint limits; target points (``compensate``): the range, and
a unit that puts targets beyond the arm's reach within it.

Several reflectors: their offsets from the tool point are unknown, so the units test (4)
runs on each row's first reflector seen, with a looser tolerance (``REFLECTOR_SCALE``: an
offset of 200 mm moves the best-fit scale by up to 12% on a Panda, and a unit moves it by
10x or more); the glitch test (2) runs on each reflector's readings; the other position
checks are not run.

After fitting (:func:`implausible_estimates`): an identified translation above 5% of the
reach or a rotation above 5 deg is no real arm's error. The guard is there for a wrong
unit, robot or tool frame, which the data determine: such an estimate is beyond the
bound by more than ``STD_MARGIN`` of its own standard deviations (``Implausible.determined``),
and the calibration refuses it, naming the parameter, unless ``force``. An estimate the
data do not determine that far (a camera's target on the last axis leaves that axis's
tilts at 13 +- 12 deg) is a weakly determined combination, not a wrong set-up: the
calibration keeps it at nominal (:func:`identification.workflow.calibrate_measurements`).
Frame 0's errors are not judged: they are the correction of the instrument frame's
start (Kabsch for a tracker; ``solvePnP`` on the design target offsets for a camera,
100-140 mm off when the targets are 100 mm from the tool point), which no bound on an
arm's errors limits.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import CalibrationError, errors_about

from .data import (
    LENGTH_UNITS,
    MAX_POSITION_MM,
    DataFileError,
    JointTable,
    MeasurementSet,
)
from .determinability import plausible_error_bounds
from .estimation import CalibrationResult, register_points, register_similarity
from .kinematic_errors import ErrorModel
from .metrics import median, rms
from .spelling import drop_option, option, pass_option, plural

__all__ = [
    "ImplausibleEstimateError",
    "TargetSet",
    "check_input",
    "check_ranges",
    "Implausible",
    "STD_MARGIN",
    "check_measurements",
    "checked_measurements",
    "CheckedMeasurements",
    "implausible_estimates",
    "MAX_POSITION_MM",
    "SCALE_TOLERANCE",
]

MAX_JOINT_RAD = 1e4
"""No revolute joint turns 1,600 times: a value beyond is a glitch."""

MAX_PIXEL = 1e6
"""No camera image is a million pixels across."""

MAX_PAYLOAD_KG = 1e5
"""No arm carries 100 t."""

SCALE_TOLERANCE = 0.05
"""A best-fit scale further than this from 1 is not the arm's errors but another unit."""

UNIT_MATCH = 0.03
"""A scale within 3% of 1/factor names that unit."""

REFLECTOR_SCALE = 0.5
"""For reflectors (module docstring): a scale further than this from 1 is another unit,
and one within this of 1/factor names it."""

GLITCH_FRACTION = 0.05
"""At most this fraction of the rows can be called glitches; more is a units problem."""


class ImplausibleEstimateError(CalibrationError):
    """An identified error larger than any real arm's (refused unless ``force``)."""

    def __init__(self, source: str, parameter: str, value: float, bound: float, unit: str):
        self.parameter, self.value, self.bound = parameter, value, bound
        shown = f"{value:.4g} mm" if unit == "mm" else f"{np.degrees(value):.3g} deg"
        limit = f"{bound:.4g} mm (5% of the arm's reach)" if unit == "mm" else "5 deg"
        super().__init__(
            f"{source}: the fit puts {parameter} at {shown}, beyond {limit}: no real arm is that "
            "far from its nominal geometry. Check the length unit (--length-unit), the robot "
            f"(--urdf) and the tool frame (--tool-frame), or {pass_option('force')} to accept it")


def _rows(indices: Sequence[int] | NDArray[np.intp]) -> str:
    shown = ", ".join(str(int(i) + 1) for i in indices[:5])
    return shown + (" ..." if len(indices) > 5 else "")


@dataclass(frozen=True, eq=False)
class TargetSet:
    """Points to reach (``compensate``): ``positions_mm`` (N, 3) in the instrument frame,
    ``base_mm`` (3,) the robot base's origin in that frame (the calibration's registration)."""

    positions_mm: NDArray[np.float64]
    base_mm: NDArray[np.float64]
    source: str
    lines: tuple[int, ...] = ()


def _refuse_beyond(data: MeasurementSet | JointTable | TargetSet, values: NDArray[np.float64],
                   bound: float | NDArray[np.float64], columns: Sequence[str], what: str) -> None:
    """Refuse the first value whose magnitude exceeds ``bound`` (NaN, an unseen entry, passes)."""
    bad = np.argwhere(np.abs(values) > bound)
    if bad.size:
        row, col = (int(i) for i in bad[0])
        raise DataFileError(data.source, f"{values[row, col]:.4g} at data row {row + 1} is beyond {what}: "
                            "a glitch, a typo or a wrong unit", line=data.lines[row] if data.lines else None,
                            column=columns[col])


def check_ranges(em: ErrorModel, data: MeasurementSet | JointTable) -> None:
    """Refuse a number outside its stated range (module docstring) before any linear algebra."""
    n = em.n_joints
    prismatic = np.array([kind != "revolute" for kind in em.joint_types])
    _refuse_beyond(data, data.q_rad, np.where(prismatic, MAX_POSITION_MM / 1000.0, MAX_JOINT_RAD),
                   [f"q{j + 1}" for j in range(n)], f"any joint's travel ({MAX_JOINT_RAD:g} rad, 10 km)")
    if data.payload_kg is not None:
        _refuse_beyond(data, data.payload_kg[:, None], MAX_PAYLOAD_KG, ["payload_kg"],
                       f"any arm's payload ({MAX_PAYLOAD_KG:g} kg)")
    if not isinstance(data, MeasurementSet):
        return
    bound, what = data.instrument_class.reading_limit
    _refuse_beyond(data, data.observations, bound, data.columns, what)


def _check_values(em: ErrorModel, data: MeasurementSet) -> None:
    src, p = data.source, data.positions_mm
    if np.all(np.ptp(p, axis=0) == 0):
        raise DataFileError(src, "x, y and z are the same in every row: the instrument did not "
                            "follow the tool", column="x")
    if len(data) > 1 and np.all(np.ptp(data.q_rad, axis=0) == 0):
        raise DataFileError(src, "every row has the same joint values: the arm never moved",
                            column="q1")
    _check_glitches(em, data, p)


def _check_glitches(em: ErrorModel, data: MeasurementSet, points: NDArray[np.float64],
                    column: str | None = None) -> None:
    """Refuse a few ``points`` (NaN: not seen) farther from their median than twice the arm's
    diameter (module docstring, 2)."""
    seen = np.flatnonzero(np.isfinite(points[:, 0]))
    distance = np.linalg.norm(points[seen] - median(points[seen], axis=0), axis=1)
    far = seen[distance > 4.0 * em.reach_mm]
    if 0 < len(far) <= max(1, int(GLITCH_FRACTION * len(seen))):
        raise DataFileError(data.source, f"data rows {_rows(far)} are {distance.max():.4g} mm from "
                            f"the other measured points, more than twice the arm's diameter "
                            f"({2 * em.reach_mm:.4g} mm): glitches or typos; remove or correct them",
                            column=column)


def _check_degrees(em: ErrorModel, data: MeasurementSet | JointTable) -> None:
    for j, kind in enumerate(em.joint_types):
        values = np.abs(data.q_rad[:, j])
        peak = float(values.max())
        reach_rad = max(abs(float(em.lower_rad[j])), abs(float(em.upper_rad[j])))
        beyond = 1.05 * reach_rad + 0.05  # clearly past the limits, not by round-off
        past = float(np.mean(values > beyond))  # a glitch row is not a unit: it warns later
        if kind == "revolute" and past > 0.25 and np.radians(peak) <= beyond:
            raise DataFileError(data.source, f"values up to {peak:.4g} are beyond the joint's "
                                f"limits (+-{reach_rad:.4g} rad) and within them read as degrees: "
                                "pass --angle-unit deg", column=f"q{j + 1}")


def _unit_of(scale: float, match: float = UNIT_MATCH) -> str | None:
    """The --length-unit whose factor undoes ``scale`` (measured = scale x nominal), if any."""
    for unit, mm_per_unit in LENGTH_UNITS.items():
        if mm_per_unit != 1.0 and abs(np.log(scale * mm_per_unit)) < np.log1p(match):
            return unit
    return None


SCALE_WARNING = 0.005
"""A best-fit scale this far from 1 is more than a real arm's errors usually explain: warn."""


def _check_unit(data: MeasurementSet, nominal: NDArray[np.float64], points_mm: NDArray[np.float64],
                tolerance: float, match: float, column: str = "x") -> float:
    """Refuse points in another unit than mm (module docstring, 4), ``nominal`` the nominal
    arm's tool points; return the best-fit scale."""
    src = data.source
    with errors_about(src):  # the same error (class, fields), naming the file
        _, scale = register_similarity(nominal, points_mm)
    if abs(np.log(scale)) > np.log1p(tolerance):
        unit = _unit_of(scale, match)
        names = {"m": "metres", "dm": "decimetres", "cm": "centimetres", "in": "inches"}
        found = (f"the nominal arm fits the measured points only scaled by {scale:.4g} (best-fit "
                 "similarity), a scale no arm error explains")
        if unit is not None:
            raise DataFileError(src, f"the positions look like {names[unit]}, not millimetres: "
                                f"{found}; pass --length-unit {unit}", column=column)
        raise DataFileError(src, f"{found}: the positions are in no unit this tool reads "
                            f"({', '.join(LENGTH_UNITS)}), or the data may belong to another robot "
                            "(pass its URDF with --urdf)", column=column)
    return scale


def _check_reflector_units(em: ErrorModel, data: MeasurementSet) -> None:
    """The glitch test on each reflector, the units test on each row's first reflector seen
    (module docstring)."""
    triples = data.observations.reshape(len(data), -1, 3)
    for k in range(triples.shape[1]):
        _check_glitches(em, data, triples[:, k], f"x{k + 1}")
    first = np.argmax(np.isfinite(triples[:, :, 0]), axis=1)
    nominal = em.positions_mm(np.zeros(em.n_parameters), data.q_rad)
    _check_unit(data, nominal, triples[np.arange(len(data)), first], REFLECTOR_SCALE, REFLECTOR_SCALE, "x1")


def _check_scale_and_robot(em: ErrorModel, data: MeasurementSet, force: bool,
                           nominal: NDArray[np.float64]) -> list[str]:
    """The units test and the other-robot test of tool points, ``nominal`` the nominal arm's."""
    src = data.source
    scale = _check_unit(data, nominal, data.positions_mm, SCALE_TOLERANCE, UNIT_MATCH)
    warnings = []
    if abs(np.log(scale)) > np.log1p(SCALE_WARNING):
        warnings.append(f"{src}: the nominal arm fits the measured points best scaled by {scale:.5g}, "
                        f"more than a real arm's errors usually change its size ({SCALE_WARNING:.1%}); "
                        "the calibration absorbs it into the link lengths: check the instrument's "
                        "scale and the URDF")
    registered = register_points(nominal, data.positions_mm).apply(nominal)
    rms_mm = rms(registered - data.positions_mm)
    bound = plausible_error_bounds(em)[0]
    if rms_mm > 2.0 * bound and not force:
        raise DataFileError(src, f"the nominal model of {em.robot.source} misses the measured "
                            f"points by {rms_mm:.4g} mm RMS after best-fit registration, more than "
                            f"twice any real arm's error ({bound:.4g} mm, 5% of its reach): the "
                            "data may belong to another robot (pass its URDF with --urdf) or "
                            f"another tool frame (--tool-frame); {option('force')} calibrates anyway")
    return warnings


def _limit_warnings(em: ErrorModel, data: MeasurementSet | JointTable, strict: bool) -> list[str]:
    """A warning for joint values beyond the robot's limits (``strict`` refuses them)."""
    src = data.source
    warnings = []
    low, high = em.lower_rad - 1e-9, em.upper_rad + 1e-9
    outside = np.argwhere((data.q_rad < low) | (data.q_rad > high))
    if outside.size:
        row, j = outside[0]
        n_rows = len(np.unique(outside[:, 0]))
        message = (f"{src}: {plural(n_rows, 'row')} {'has' if n_rows == 1 else 'have'} joint values "
                   f"outside the robot's limits (first: data row {row + 1}, column q{j + 1} = "
                   f"{data.q_rad[row, j]:.6g} rad, limits {em.lower_rad[j]:.6g}..{em.upper_rad[j]:.6g})")
        if strict:
            raise DataFileError(src, message.split(": ", 1)[1] + f"; {drop_option('strict')} to accept them")
        warnings.append(message)
    return warnings


def _warnings(em: ErrorModel, data: MeasurementSet, strict: bool) -> list[str]:
    src = data.source
    warnings = _limit_warnings(em, data, strict)
    tool_points = data.instrument_class.tool_points
    measured = data.positions_mm if tool_points else np.nan_to_num(data.observations, nan=-1e300)
    first, counts = _equal_rows(np.hstack([data.q_rad, measured]))
    if (counts > 1).any():
        dup = sorted(int(i) for i in first[counts > 1])
        warnings.append(f"{src}: {int((counts - 1).sum())} duplicated rows (first copies at data rows "
                        f"{_rows(dup)})")
    return warnings


def _equal_rows(rows: NDArray[np.float64]) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """For each set of equal rows, its first row's index and how many there are: those of
    ``np.unique(rows, axis=0, return_index=True, return_counts=True)`` in another order.

    Only rows whose first number another row shares can have a copy: one sort of the first
    column finds them, and one stable lexicographic sort of those rows groups them (a tenth
    of np.unique's time on rows as records; at 100,000 measured rows, where a copy is rare,
    a twentieth of the lexicographic sort of every row, issue 22). Every other row is a set
    of its own."""
    if not len(rows):
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    by_first = np.argsort(rows[:, 0], kind="stable")
    ordered_first = rows[by_first, 0]
    same = ordered_first[1:] == ordered_first[:-1]
    shared = np.zeros(len(rows), bool)
    shared[by_first[1:][same]] = shared[by_first[:-1][same]] = True
    candidates, alone = np.flatnonzero(shared), np.flatnonzero(~shared)
    order = candidates[np.lexsort(rows[candidates].T[::-1])]
    ordered = rows[order]
    starts = np.flatnonzero(np.r_[True, np.any(ordered[1:] != ordered[:-1], axis=1)])[:len(order)]
    return (np.concatenate([alone, order[starts]]),
            np.concatenate([np.ones(len(alone), np.intp), np.diff(np.r_[starts, len(order)])]))


class CheckedMeasurements(NamedTuple):
    """What :func:`checked_measurements` found."""

    warnings: list[str]
    """Each naming the file."""
    nominal_mm: NDArray[np.float64] | None
    """The nominal arm's tool point of every row, (N, 3) mm, as the checks computed them: the
    calibration's registration and record use them (None: an instrument with readings of its own)."""


def check_measurements(
    em: ErrorModel, data: MeasurementSet, strict: bool = False, force: bool = False
) -> list[str]:
    """The warnings of :func:`checked_measurements` (module docstring)."""
    return checked_measurements(em, data, strict, force).warnings


def checked_measurements(
    em: ErrorModel, data: MeasurementSet, strict: bool = False, force: bool = False
) -> CheckedMeasurements:
    """Refuse data that cannot be this arm in these units (module docstring); return warnings,
    and the nominal tool points the checks computed.

    An instrument with readings of its own (several reflectors, a camera, planes) gets the
    joint checks only, and reflectors the units test: their positions are not the tool
    point's.

    Args:
        em: The error model of the arm the data should be of.
        data: The measurements read, with their source.
        strict: Refuse joint values beyond the limits instead of warning.
        force: Accept glitch rows and another robot's data, with a warning.

    Returns:
        The warnings, each naming the file, and the nominal arm's tool points of the rows.
    """
    check_ranges(em, data)
    _check_degrees(em, data)
    if not data.instrument_class.tool_points:
        if data.measurement_kind == "reflectors":
            _check_reflector_units(em, data)
        return CheckedMeasurements(_warnings(em, data, strict), None)
    _check_values(em, data)
    nominal = em.positions_mm(np.zeros(em.n_parameters), data.q_rad)
    warnings = _check_scale_and_robot(em, data, force, nominal) + _warnings(em, data, strict)
    return CheckedMeasurements(warnings, nominal)


def _check_targets(em: ErrorModel, targets: TargetSet) -> None:
    """Refuse targets beyond 10 km, and targets beyond the arm's reach that a unit would put
    within it (metres read as millimetres)."""
    _refuse_beyond(targets, targets.positions_mm, MAX_POSITION_MM, "xyz", "any instrument's range (10 km)")

    def within(mm_per_unit: float) -> float:
        offset = targets.positions_mm * mm_per_unit - targets.base_mm
        return float(np.mean(np.linalg.norm(offset, axis=1) <= 1.1 * em.reach_mm))

    if within(1.0) >= 0.5:
        return
    unit = next((u for u, factor in LENGTH_UNITS.items() if factor > 1.0 and within(factor) >= 0.9), None)
    if unit is not None:
        raise DataFileError(targets.source, f"{1 - within(1.0):.0%} of the targets are beyond the arm's "
                            f"reach ({em.reach_mm:.4g} mm from its base) and within it read in {unit}: pass "
                            f"--length-unit {unit}", column="x")


def check_input(em: ErrorModel, data: MeasurementSet | JointTable | TargetSet, strict: bool = False,
                force: bool = False) -> list[str]:
    """Every command's check of what it read (module docstring): refuse what cannot be this arm
    in these units (:class:`DataFileError`, naming the file, line and column, and the option that
    fixes it); return the warnings (joint values beyond the limits; ``strict`` refuses them).

    Args:
        em: The error model of the arm the input should be of.
        data: What a command read: measurements, joint values or targets.
        strict: Refuse joint values beyond the limits instead of warning.
        force: Accept glitch rows and another robot's data, with a warning.

    Returns:
        The warnings, each naming the file.
    """
    if isinstance(data, MeasurementSet):
        return check_measurements(em, data, strict, force)
    if isinstance(data, TargetSet):
        _check_targets(em, data)
        return []
    check_ranges(em, data)
    _check_degrees(em, data)
    return _limit_warnings(em, data, strict)


STD_MARGIN = 3.0
"""An estimate is put beyond a real arm's errors by the data when |value| - STD_MARGIN x std
still exceeds the bound (a 3-sigma statement: the data exclude every plausible value)."""


class Implausible(NamedTuple):
    """An estimate beyond a real arm's errors."""

    parameter: str
    value: float
    """mm or rad (``unit``)."""
    std: float
    bound: float
    unit: str

    @property
    def determined(self) -> bool:
        """The data exclude every plausible value: |value| - STD_MARGIN x std > bound."""
        return abs(self.value) - STD_MARGIN * self.std > self.bound

    def shown(self) -> str:
        """'18.1 deg (std 9.6 deg), beyond 5 deg' or '120 mm (std 0.5 mm), beyond 108 mm'."""
        scale, unit = (1.0, "mm") if self.unit == "mm" else (float(np.degrees(1.0)), "deg")
        return (f"{self.value * scale:.3g} {unit} (std {self.std * scale:.2g} {unit}), beyond "
                f"{self.bound * scale:.3g} {unit}")

    def error(self, source: str) -> ImplausibleEstimateError:
        return ImplausibleEstimateError(source, self.parameter, self.value, self.bound, self.unit)


def implausible_estimates(result: CalibrationResult) -> list[Implausible]:
    """Every estimate beyond a real arm's errors, worst first; frame 0's not (the module
    docstring: they correct the instrument frame's start)."""
    translation_mm, rotation_rad = plausible_error_bounds(result.error_model)
    out = []
    for name, (value, std) in result.estimates.items():
        parameter = result.error_model.layout[name]
        if parameter.frame_index == 0:
            continue
        bound, unit = (translation_mm, "mm") if parameter.is_translation else (rotation_rad, "rad")
        if abs(value) > bound:
            out.append(Implausible(name, value, std, bound, unit))
    return sorted(out, key=lambda item: -abs(item.value) / item.bound)
