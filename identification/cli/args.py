"""What the commands share: argparse types that refuse a bad value in one line, the options
several commands take, the input check, and the pose file that accuracy and rehearse read.

Nothing here imports numpy or Pinocchio at import time: building the parser stays light.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from identification.checks import TargetSet
    from identification.data import JointTable, MeasurementSet
    from identification.kinematic_errors import ErrorModel


def whole_number(minimum: int, maximum: int | None = None) -> Callable[[str], int]:
    """An argparse type: an integer >= ``minimum`` and, for a size, <= ``maximum``: a size is
    refused in one line before anything is allocated, not after the machine's memory."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a whole number, got {text[:40]!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {value}")
        if maximum is not None and value > maximum:
            raise argparse.ArgumentTypeError(f"must be at most {maximum:,}, got {value:,}")
        return value

    return parse


def _number(text: str, refusal: str) -> float:
    """``text`` as a float (NaN and infinities too: the caller bounds it), else ``refusal``."""
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(refusal) from None


def non_negative(text: str) -> float:
    """An argparse type: a finite number >= 0."""
    value = _number(text, f"must be a number, got {text!r}")
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return value


MAX_POSES = 1_000_000
"""The most poses simulate and demo make (calibrate is measured on 600,000)."""

MAX_CONFIGURATIONS = 100_000
"""The most random configurations verify and export-dh check at (10^8 took 17 GB)."""


MEASUREMENT_KINDS = ("point", "pose", "reflectors", "planes", "camera", "board", "eye_in_hand",
                     "board_intrinsics")
"""identification.instruments.MEASUREMENT_MODELS's kinds, spelled out: importing the instruments
loads numpy and Pinocchio, and building the parser must not (tests/test_instrument_contract.py
ties the two)."""

HAND_EYE_METHODS = ("tsai", "park", "daniilidis")
"""identification.instruments.eye_in_hand.HAND_EYE_METHODS, spelled out for the same reason
(tests/test_eye_in_hand.py ties the two)."""


def seed_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=whole_number(0), default=0,
                   help="seed of the random numbers; the same seed gives the same output (default 0)")


def simulation_args(p: argparse.ArgumentParser, images: bool = False) -> None:
    """The options of a simulation; ``images``: --poses and --heldout default to None, and
    their help states simulate --images's defaults (30, 20) beside 100."""
    robot_args(p)
    also = (", with --images 30", ", with --images 20") if images else ("", "")
    p.add_argument("--poses", type=whole_number(1, MAX_POSES), default=None if images else 100,
                   help=f"calibration poses (default 100{also[0]}; at most {MAX_POSES:,})")
    p.add_argument("--heldout", type=whole_number(1, MAX_POSES), default=None if images else 100,
                   help=f"held-out poses (default 100{also[1]}; at most {MAX_POSES:,})")
    p.add_argument("--noise-mm", type=in_range(0.0, NOISE_RANGES["mm"][1], "mm"), default=0.05,
                   help="measurement noise (standard deviation per coordinate), mm (0 to 100; default 0.05)")
    p.add_argument("--measurement", choices=("point", "pose"), default="point",
                   help="what the simulated instrument measures: the tool point, or the tool frame's "
                        "full pose (default point)")
    p.add_argument("--rotation-noise-deg", type=in_range(0.0, NOISE_RANGES["deg"][1], "deg"), default=0.01,
                   help="orientation noise per axis of a pose measurement, deg (0 to 10; default 0.01)")
    seed_arg(p)


def check_input(em: ErrorModel, data: MeasurementSet | JointTable | TargetSet, strict: bool = False,
                force: bool = False) -> None:
    """Every command's input policy (:func:`identification.checks.check_input`): refuse, or
    print its warnings on stderr."""
    from ..checks import check_input as check

    for warning in check(em, data, strict, force):
        print(f"warning: {warning}", file=sys.stderr)


NOISE_RANGES = {"mm": (1e-4, 100.0), "deg": (1e-4, 10.0), "px": (1e-3, 100.0)}
"""The stated noise an option may give, by unit: outside, the fit's weights are absurd (a
rotation noise of 1e-6 deg kept every translation at nominal and wrote a calibration 36x worse)."""


def stated_noise(unit: str) -> Callable[[str], float]:
    """An argparse type: a stated noise in ``unit``, within NOISE_RANGES."""
    return in_range(*NOISE_RANGES[unit], unit)


PAYLOAD_RANGE_KG = (0.0, 1e5)
"""A payload option's range, as a file's payload_kg column (identification.checks.MAX_PAYLOAD_KG)."""


def in_range(low: float, high: float, unit: str) -> Callable[[str], float]:
    """An argparse type: a number from ``low`` to ``high`` ``unit``."""

    def parse(text: str) -> float:
        value = _number(text, f"not a number: {text!r}")
        if not low <= value <= high:  # NaN fails too
            raise argparse.ArgumentTypeError(f"must be between {low:g} and {high:g} {unit}, got {text}")
        return value

    return parse


def positive_float(text: str) -> float:
    """An argparse type: a finite number > 0."""
    value = _number(text, f"not a number: {text!r}")
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


MAX_TOLERANCE_MM = 1000.0
"""The largest --tolerance-mm (history --diff, report --history): 1 m, beyond any arm's drift;
1e308 overflowed the trend's drawing."""


def tolerance_mm(text: str) -> float:
    """An argparse type: a tool-position tolerance, > 0 and at most :data:`MAX_TOLERANCE_MM` mm."""
    value = positive_float(text)
    if value > MAX_TOLERANCE_MM:
        raise argparse.ArgumentTypeError(f"must be at most {MAX_TOLERANCE_MM:g} mm, got {text}")
    return value


def robot_args(p: argparse.ArgumentParser, urdf_default: str = "the bundled TA-40",
               tool_frame_default: str = "tool") -> None:
    p.add_argument("--urdf", help=f"robot URDF (default: {urdf_default})")
    p.add_argument("--tool-frame", help=f"frame whose position is measured (default: {tool_frame_default})")


def json_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true",
                   help="print one JSON object on stdout (for scripts) instead of the text lines")


def angle_unit_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--angle-unit", choices=("rad", "deg"), default="rad",
                   help="unit of the joint columns (default rad)")


def unit_args(p: argparse.ArgumentParser) -> None:
    angle_unit_arg(p)
    p.add_argument("--length-unit", choices=("mm", "cm", "dm", "m", "in"), default="mm",
                   help="unit of the x, y, z columns and of prismatic joint columns (default mm)")


def strict_arg(p: argparse.ArgumentParser, also: str = "") -> None:
    p.add_argument("--strict", action="store_true",
                   help=f"refuse (exit 2, nothing written) joint values outside the robot's limits{also} "
                        "(default: warn)")


def force_arg(p: argparse.ArgumentParser, help: str) -> None:
    p.add_argument("--force", action="store_true", help=help)


FORCE_FILE = "replace --out if a regular file is there (never an input, a link, a device, a package file)"
"""--force of a one-file output (identification.outputs.check_output_file)."""


MAX_POSE_ROWS = 100_000
"""The most poses a pose file holds for accuracy and rehearse (each is a block of the
information matrix; 100,000 take 100 MB)."""


def joint_columns(n_joints: int) -> list[str]:
    """The header of a pose file: q1..qn (rad)."""
    return [f"q{j + 1}" for j in range(n_joints)]


def read_poses(path: str, n_joints: int, angle_unit: str = "rad",
               joint_types: tuple[str, ...] | None = None) -> JointTable:
    """The configurations of a pose file (header q1..qn, rad or ``angle_unit``), with its
    lines; at most :data:`MAX_POSE_ROWS` of them."""
    from ta40_pin.errors import CalibrationError

    from ..data import JointTable, joint_factors, read_columns

    values, lines = read_columns(path, joint_columns(n_joints), "poses")
    if len(values) > MAX_POSE_ROWS:
        raise CalibrationError(f"{path}: {len(values):,} poses; at most {MAX_POSE_ROWS:,} are read")
    q = values * joint_factors(joint_types or ("revolute",) * n_joints, angle_unit)
    return JointTable(q, None, str(path), lines)


def pair(text: str) -> tuple[float, float]:
    """An argparse type: two comma-separated finite numbers (MIN,MAX)."""
    values = numbers(text, 2)
    return values[0], values[1]


def triple(text: str) -> tuple[float, float, float]:
    """An argparse type: three comma-separated finite numbers (X,Y,Z)."""
    values = numbers(text, 3)
    return values[0], values[1], values[2]


def numbers(text: str, count: int) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be {count} comma-separated numbers, got {text!r}") from None
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"must be {count} comma-separated finite numbers, got {text!r}")
    return values
