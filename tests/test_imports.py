"""A command imports only what it uses (issue 22): ``calibrate`` of a tracker file loads no
OpenCV (cameras), matplotlib or Jinja2 (the report), nor scikit-learn: the residual GP's
marginal likelihood is numpy and scipy (scikit-learn's arithmetic, tested to the bit).
Each run is a fresh interpreter: ``sys.modules`` after ``main``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from identification.cli import COMMAND_MODULES

UR5 = Path(__file__).resolve().parent.parent / "data" / "ur5_gts3800"
HEAVY = ("cv2", "matplotlib", "jinja2", "sklearn")
OTHER_COMMANDS = tuple(f"identification.cli.{m}" for m in COMMAND_MODULES
                       if m not in ("calibrate", "history"))
"""Command modules that ``calibrate`` does not import (it builds its own subparser alone):
``history`` is not here: calibrate's module uses its argument helpers. Nor does it import
threadpoolctl: the command line starts every BLAS pool with one thread (identification.threads),
when no thread count is set for them (the child runs without the runner's *_NUM_THREADS)."""

OTHER_INSTRUMENTS = tuple(f"identification.instruments.{m}" for m in (
    "pose", "reflectors", "planes", "camera", "board", "eye_in_hand", "board_intrinsics"))
GEOMETRIC_UNUSED = ("numpy.polynomial", "numpy.ma", *OTHER_INSTRUMENTS, "identification.hand_eye_record",
                    "identification.urdf_gap", "identification.terms")
"""Not loaded by a geometric calibration either: the robust fit's Gauss-Hermite rule is written
out (identification.robust), not computed by numpy.polynomial at import (4 ms); its medians and
quartiles are identification.metrics', not numpy's (whose first call imports numpy.ma: 10 ms).
Nor the instruments of other files than a tracker's points (identification.instruments imports
each on first use), the record of a camera on the tool, calibrated.urdf's gap to a model with
joint terms, or the joint terms themselves (issue 22)."""

_CHILD = """
import json, sys
from identification.cli import main
status = main(sys.argv[2:])
watched = %r + tuple(sys.argv[1].split())
print(json.dumps({"status": status, "loaded": sorted(m for m in watched if m in sys.modules)}))
""" % (HEAVY + OTHER_COMMANDS + ("threadpoolctl",),)


def loaded_after(args: list[str], also: tuple[str, ...] = ()) -> list[str]:
    """The :data:`HEAVY` packages, :data:`OTHER_COMMANDS`, threadpoolctl and the modules ``also``
    in ``sys.modules`` after ``ta40-calib ARGS`` in a new process."""
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}  # a user's default
    proc = subprocess.run([sys.executable, "-c", _CHILD, " ".join(also), *args], capture_output=True,
                          text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["status"] == 0, proc.stderr
    return list(result["loaded"])


def test_a_geometric_calibration_of_a_tracker_file_imports_no_camera_report_gp_or_quadrature_library(
        tmp_path):
    args = ["calibrate", str(UR5 / "calib.csv"), "--urdf", str(UR5 / "robot.urdf"),
            "--out", str(tmp_path / "out"), "--model", "geometric"]
    assert loaded_after(args, GEOMETRIC_UNUSED) == []


@pytest.mark.slow
def test_the_default_calibration_fits_its_residual_gp_without_scikit_learn(tmp_path):
    """``auto`` cross-validates ``<chosen>+gp`` on the UR5's tracker file (and takes it):
    the GP is fitted without importing scikit-learn (about 1 s), OpenCV, matplotlib or Jinja2."""
    args = ["calibrate", str(UR5 / "calib.csv"), "--urdf", str(UR5 / "robot.urdf"),
            "--out", str(tmp_path / "out")]
    assert loaded_after(args) == []


def test_the_instruments_registry_lists_its_instruments_without_importing_them():
    """dir() of a package with lazy exports has its own globals and the lazy names, and the
    instruments' registry is shown (as a log line would) without importing an instrument."""
    code = ("import sys, identification.instruments as I; r = repr(I.MEASUREMENT_MODELS); "
            "print('PoseMeasurement' in r, 'identification.instruments.pose' in sys.modules, "
            "{'measurement_model', 'PoseMeasurement', 'MEASUREMENT_MODELS'} <= set(dir(I)))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.stdout.split() == ["True", "False", "True"], proc.stderr
