"""Compensated joint commands: reachable targets to 1e-6 mm on the calibrated URDF, the rest flagged."""

from __future__ import annotations

import functools
import os
import subprocess
import sys

import numpy as np
import pytest

from identification.compensation import (
    STARTS,
    PinocchioPredictor,
    StartTable,
    compensate,
    grid_starts,
    joint_space_starts,
    reachable,
)
from identification.kinematic_errors import ErrorModel
from identification.record import CalibrationRecord
from identification.simulation import simulate
from identification.workflow import calibrate_measurements, load_robot

from .conftest import pinocchio_tool_positions_mm as _forward_mm


@functools.cache
def _record(arm: str = "ta40") -> CalibrationRecord:
    """A geometric calibration of a simulated ``arm`` (ta40, ur5 or panda)."""
    from ta40_pin.robots import load_robot_by_name

    from .conftest import UR5_DATA

    robot = {"ta40": load_robot, "ur5": lambda: load_robot(UR5_DATA / "robot.urdf"),
             "panda": lambda: load_robot_by_name("panda")}[arm]()
    experiment = simulate(ErrorModel(robot), 60, 5, seed=4)
    return CalibrationRecord.from_calibration(robot, calibrate_measurements(robot, experiment.calibration,
                                                                            model="geometric"))


def _predictors(arm: str = "ta40") -> tuple[PinocchioPredictor, PinocchioPredictor]:
    """(calibrated, registered nominal) of :func:`_record`."""
    record = _record(arm)
    return (PinocchioPredictor(record.calibrated_robot()),
            PinocchioPredictor(record.nominal_robot(), record.registration.transform()))


def _targets(n: int, seed: int) -> np.ndarray:
    calibrated = _record().calibrated_robot()
    em = ErrorModel(calibrated)
    q = np.random.default_rng(seed).uniform(0.8 * em.lower_rad, 0.8 * em.upper_rad, (n, em.n_joints))
    return _forward_mm(calibrated, q)


def test_the_predictor_jacobian_is_the_finite_difference_of_its_positions():
    predictor = PinocchioPredictor(_record().calibrated_robot())
    q = np.array([0.3, -0.4, 0.7, 1.1, -0.6, 0.2])
    _, jac = predictor(q)
    h = 1e-6
    numeric = np.column_stack([(predictor(q + h * e)[0] - predictor(q - h * e)[0]) / (2 * h)
                               for e in np.eye(6)])
    np.testing.assert_allclose(jac, numeric, atol=1e-5)


def test_reachable_targets_are_reached_within_1e_6_mm_inside_the_joint_limits():
    record = _record()
    calibrated = PinocchioPredictor(record.calibrated_robot())
    nominal = PinocchioPredictor(record.nominal_robot(), record.registration.transform())
    targets = _targets(12, seed=5)
    result = compensate(calibrated, nominal, targets, calibrated.lower_rad, calibrated.upper_rad)
    assert result.reachable.all()
    reached = _forward_mm(record.calibrated_robot(), result.q_rad)
    assert np.linalg.norm(reached - targets, axis=1).max() < 1e-6
    assert np.all(result.q_rad >= calibrated.lower_rad) and np.all(result.q_rad <= calibrated.upper_rad)
    # the nominal commands reach the targets on the nominal arm, and miss on the calibrated one
    assert np.isfinite(result.nominal_q_rad).all()
    miss = np.linalg.norm(_forward_mm(record.calibrated_robot(), result.nominal_q_rad) - targets, axis=1)
    assert miss.min() > 0.1


@pytest.mark.parametrize("arm", ["ta40", "ur5", "panda"])
def test_every_target_of_the_calibrated_arm_anywhere_in_its_joint_limits_is_reached(arm):
    """Targets from FK of calibrated.urdf at random joints over the whole of each range (the
    old 3-per-joint start grid missed the TA-40's near q1 = +-2.8): every one is reached to
    1e-6 mm, as Pinocchio computes it on the URDF itself, inside the limits, and the command
    stays by the nominal solution, on its branch and redundancy (the arms differ by
    millimetres: the commands by tens of mrad), the redundant Panda's included."""
    calibrated, nominal = _predictors(arm)
    robot = _record(arm).calibrated_robot()
    q = np.random.default_rng(21).uniform(calibrated.lower_rad, calibrated.upper_rad,
                                          (100, calibrated.n_joints))
    targets = _forward_mm(robot, q)
    result = compensate(calibrated, nominal, targets, calibrated.lower_rad, calibrated.upper_rad)
    assert result.reachable.all(), np.flatnonzero(~result.reachable)
    assert np.linalg.norm(_forward_mm(robot, result.q_rad) - targets, axis=1).max() < 1e-6
    assert np.all(result.q_rad >= calibrated.lower_rad) and np.all(result.q_rad <= calibrated.upper_rad)
    assert np.isfinite(result.nominal_q_rad).all()
    moved = np.abs(result.q_rad - result.nominal_q_rad).max(axis=1)
    assert np.median(moved) < 0.03 and moved.max() < 0.5  # the nominal's branch, another is > 1 rad away


def test_the_start_table_spreads_over_every_joint_range_and_its_nearest_tool_comes_first():
    calibrated, nominal = _predictors()
    starts = joint_space_starts(calibrated.lower_rad, calibrated.upper_rad)
    assert starts.shape == (STARTS, 6)
    assert np.all(starts > calibrated.lower_rad) and np.all(starts < calibrated.upper_rad)
    for j, joint_range in enumerate(zip(calibrated.lower_rad, calibrated.upper_rad)):
        counts = np.histogram(starts[:, j], bins=10, range=joint_range)[0]  # every tenth of every range
        assert counts.min() > 0.8 * STARTS / 10, (j, counts)
    table = StartTable(nominal, starts[:500])
    target = nominal(starts[123])[0] + 0.01
    nearest = table.nearest(target, 3)
    distances = [np.linalg.norm(nominal(q)[0] - target) for q in nearest]
    brute = np.sort(np.linalg.norm(np.array([nominal(q)[0] for q in starts[:500]]) - target, axis=1))[:3]
    np.testing.assert_allclose(distances, brute, rtol=1e-12)


def test_compensate_and_reachable_take_the_starts_as_an_array_or_as_a_shared_table_alike():
    """A :class:`StartTable` of the nominal arm gives the same commands as its starts array."""
    calibrated, nominal = _predictors()
    targets = _targets(3, seed=8)
    lower, upper = calibrated.lower_rad, calibrated.upper_rad
    starts = grid_starts(lower, upper, 2)
    table = StartTable(nominal, starts)
    by_array = compensate(calibrated, nominal, targets, lower, upper, starts=starts)
    by_table = compensate(calibrated, nominal, targets, lower, upper, starts=table)
    np.testing.assert_array_equal(by_table.q_rad, by_array.q_rad)
    assert by_table.reachable.all()
    np.testing.assert_array_equal(reachable(nominal, targets, lower, upper, table),
                                  reachable(nominal, targets, lower, upper, starts))


def test_a_target_out_of_reach_or_behind_the_joint_limits_is_flagged_not_returned_as_reached():
    record = _record()
    calibrated = PinocchioPredictor(record.calibrated_robot())
    nominal = PinocchioPredictor(record.nominal_robot(), record.registration.transform())
    far = _targets(1, seed=6) + [[5000.0, 0.0, 0.0]]
    # limits that hold joint 1 in a narrow band: a target on the far side is out of them
    lower, upper = calibrated.lower_rad.copy(), calibrated.upper_rad.copy()
    lower[0], upper[0] = -0.1, 0.1
    behind = calibrated(np.array([np.pi, 0.3, 0.5, 0.0, 0.4, 0.0]))[0][None]
    for target, lo, up in ((far, calibrated.lower_rad, calibrated.upper_rad), (behind, lower, upper)):
        result = compensate(calibrated, nominal, target, lo, up, starts=grid_starts(lo, up, 2))
        assert not result.reachable[0] and result.residual_mm[0] > 10.0
        assert np.linalg.norm(_forward_mm(record.calibrated_robot(), result.q_rad)[0] - target[0]) == \
            pytest.approx(result.residual_mm[0], rel=1e-9)


def _run(*args):
    return subprocess.run([sys.executable, "-m", "identification.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=300)


def test_compensate_writes_one_row_per_target_in_order_and_flags_the_unreachable(tmp_path):
    directory = _record().write(tmp_path / "cal")
    targets = np.vstack([_targets(3, seed=8), [[9e4, 0.0, 0.0]]])
    path = tmp_path / "targets.csv"
    rows = "".join(",".join(map(repr, t)) + "\n" for t in targets.tolist())
    path.write_text("# targets, mm\nx,y,z\n" + rows)
    out = tmp_path / "commands.csv"
    proc = _run("compensate", directory / "calibrated.urdf", path, "--out", out)
    assert proc.returncode == 0, proc.stderr
    assert "4 targets, 3 reachable" in proc.stdout and "line 6 (target 4): not reachable" in proc.stderr
    values = np.loadtxt(out, delimiter=",", comments="#", skiprows=2)
    header = out.read_text().splitlines()[1]
    assert header == "q1,q2,q3,q4,q5,q6,residual_mm,reachable"
    assert values[:, -1].tolist() == [1, 1, 1, 0]
    reached = _forward_mm(_record().calibrated_robot(), values[:3, :6])
    assert np.linalg.norm(reached - targets[:3], axis=1).max() < 1e-6  # in input order

    strict = tmp_path / "strict.csv"
    proc = _run("compensate", directory, path, "--out", strict, "--strict")
    assert proc.returncode == 2 and "line 6 (target 4)" in proc.stderr and not strict.exists()

    path.write_text("x,y\n1,2\n")
    proc = _run("compensate", directory, path, "--out", strict)
    assert proc.returncode == 2 and "header of a targets file must be x,y,z" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and not strict.exists()


def test_on_the_real_ur5_calibration_every_measured_held_out_point_is_reached_and_the_dh_table_holds():
    """Real laser-tracker data: calibrated on calib.csv; the points measured in valid.csv are
    targets the arm did reach, so each must be reachable on the calibrated model."""
    from identification.data import read_measurements
    from identification.dh_export import export_calibration, max_difference_mm

    from .conftest import UR5_DATA

    robot = load_robot(UR5_DATA / "robot.urdf")
    calibration = calibrate_measurements(robot, read_measurements(UR5_DATA / "calib.csv", 6),
                                         model="geometric")
    record = CalibrationRecord.from_calibration(robot, calibration)
    valid = read_measurements(UR5_DATA / "valid.csv", 6)
    calibrated = PinocchioPredictor(record.calibrated_robot())
    nominal = PinocchioPredictor(record.nominal_robot(), record.registration.transform())
    targets = valid.positions_mm[:20]
    result = compensate(calibrated, nominal, targets, calibrated.lower_rad, calibrated.upper_rad)
    assert result.reachable.all()
    assert np.linalg.norm(_forward_mm(record.calibrated_robot(), result.q_rad) - targets, axis=1).max() < 1e-6
    assert max_difference_mm(export_calibration(record), record.calibrated_robot()) < 1e-6


class _JointTermModel:
    """A stand-in for a complete calibrated model: the calibrated URDF at q + dq(q, payload),
    dq a transmission harmonic plus a payload-proportional droop of joint 2 (mrad)."""

    def __init__(self, geometric: PinocchioPredictor):
        self.geometric = geometric

    def joint_offsets(self, q: np.ndarray, payload_kg) -> np.ndarray:
        dq = 2e-3 * np.sin(2 * q + 0.3)
        load = np.zeros(len(q)) if payload_kg is None else np.asarray(payload_kg)
        dq[:, 1] += 1e-3 * load
        return dq

    def positions_mm(self, q_rad, payload_kg=None) -> np.ndarray:
        q = np.asarray(q_rad, float)
        return np.array([self.geometric(v)[0] for v in q + self.joint_offsets(q, payload_kg)])


def test_a_complete_model_with_joint_terms_is_compensated_through_its_positions_alone():
    from identification.compensation import ModelPredictor

    record = _record()
    geometric = PinocchioPredictor(record.calibrated_robot())
    nominal = PinocchioPredictor(record.nominal_robot(), record.registration.transform())
    model = _JointTermModel(geometric)
    targets = _targets(6, seed=11)
    predictor = ModelPredictor(model, 6, payload_kg=5.0)
    q = np.array([0.2, -0.3, 0.5, 0.4, 0.6, -0.2])
    _, jac = predictor(q)
    step = 1e-4  # the Jacobian against a coarser difference of the model itself
    coarse = np.column_stack([(model.positions_mm([q + step * e], [5.0])[0]
                               - model.positions_mm([q - step * e], [5.0])[0]) / (2 * step)
                              for e in np.eye(6)])
    np.testing.assert_allclose(jac, coarse, rtol=1e-4, atol=1e-3)
    result = compensate(predictor, nominal, targets, geometric.lower_rad, geometric.upper_rad)
    assert result.reachable.all()
    reached = model.positions_mm(result.q_rad, np.full(6, 5.0))
    assert np.linalg.norm(reached - targets, axis=1).max() < 1e-6
    geometric_only = compensate(geometric, nominal, targets, geometric.lower_rad, geometric.upper_rad)
    missed = model.positions_mm(geometric_only.q_rad, np.full(6, 5.0)) - targets
    assert np.linalg.norm(missed, axis=1).min() > 0.1  # the joint terms matter


def test_a_complete_model_is_solved_on_its_geometric_part_then_refined_on_the_model_for_every_target():
    """With calibrated.urdf beside it (``geometric``), a complete model is solved there and
    refined on the model itself: targets from the model's FK over the whole joint ranges are
    all reached, to 1e-6 mm on the model's own positions, inside the limits."""
    from identification.compensation import ModelPredictor

    geometric, nominal = _predictors()
    model = _JointTermModel(geometric)
    q = np.random.default_rng(23).uniform(geometric.lower_rad, geometric.upper_rad, (40, 6))
    targets = model.positions_mm(q, np.full(len(q), 5.0))
    predictor = ModelPredictor(model, 6, payload_kg=5.0, geometric=geometric)
    result = compensate(predictor, nominal, targets, geometric.lower_rad, geometric.upper_rad)
    assert result.reachable.all()
    reached = model.positions_mm(result.q_rad, np.full(len(q), 5.0))
    assert np.linalg.norm(reached - targets, axis=1).max() < 1e-6
    assert np.all(result.q_rad >= geometric.lower_rad) and np.all(result.q_rad <= geometric.upper_rad)
    on_urdf = np.linalg.norm(_forward_mm(_record().calibrated_robot(), result.q_rad) - targets, axis=1)
    assert on_urdf.min() > 0.1  # the joint terms matter: the URDF's solution would not do


def test_refine_takes_the_geometric_solutions_onto_a_model_with_joint_terms():
    from identification.compensation import ModelPredictor, refine

    geometric, nominal = _predictors()
    model = _JointTermModel(geometric)
    q = np.random.default_rng(24).uniform(0.8 * geometric.lower_rad, 0.8 * geometric.upper_rad, (20, 6))
    targets = model.positions_mm(q, None)
    start = compensate(geometric, nominal, targets, geometric.lower_rad, geometric.upper_rad).q_rad
    predictor = ModelPredictor(model, 6, geometric=geometric)
    before = np.linalg.norm(predictor.positions_mm(start) - targets, axis=1)
    q_out, residual = refine(predictor, geometric, targets, start, geometric.lower_rad, geometric.upper_rad)
    assert before.min() > 0.1 and residual.max() < 1e-6
    np.testing.assert_allclose(residual, np.linalg.norm(model.positions_mm(q_out) - targets, axis=1))


def test_compensate_on_a_compliance_calibration_reaches_every_target_on_model_json(tmp_path, capsys):
    """The command line on a sagging arm's full calibration: targets from model.json's own FK
    at random joints over the whole ranges are all reachable; the written commands put
    model.json's arm (read back independently) on them to 1e-6 mm."""
    from identification.calibrated_model import CalibratedModel
    from identification.cli import main

    assert main(["simulate", "--poses", "60", "--heldout", "5", "--deflection-mm", "1.5", "--out",
                 str(tmp_path / "sim")]) == 0
    assert main(["calibrate", str(tmp_path / "sim" / "calibration.csv"), "--model", "full", "--out",
                 str(tmp_path / "cal")]) == 0
    robot = load_robot()
    model = CalibratedModel.load(tmp_path / "cal")
    em = ErrorModel(robot)
    targets = model.positions_mm(np.random.default_rng(31).uniform(em.lower_rad, em.upper_rad, (30, 6)))
    path = tmp_path / "targets.csv"
    path.write_text("x,y,z\n" + "".join(",".join(map(repr, t)) + "\n" for t in targets.tolist()))
    capsys.readouterr()
    assert main(["compensate", str(tmp_path / "cal"), str(path), "--out", str(tmp_path / "q.csv")]) == 0
    out = capsys.readouterr().out
    assert "30 targets, 30 reachable" in out and "model.json" in out, out
    values = np.loadtxt(tmp_path / "q.csv", delimiter=",", comments="#", skiprows=2)
    assert values[:, -1].tolist() == [1] * 30
    assert np.linalg.norm(model.positions_mm(values[:, :6]) - targets, axis=1).max() < 1e-6


def test_compensate_logs_its_stage_and_each_target_for_the_progress_line(caplog):
    """The command line's progress line (identification.progress) comes from these records."""
    import logging

    calibrated, nominal = _predictors()
    with caplog.at_level(logging.DEBUG, logger="identification.compensation"):
        compensate(calibrated, nominal, _targets(3, seed=41), calibrated.lower_rad, calibrated.upper_rad)
    messages = [r.getMessage() for r in caplog.records if r.name == "identification.compensation"]
    assert messages == ["compensating 3 targets", "1 of 3 targets", "2 of 3 targets", "3 of 3 targets"]


def test_compensate_help_states_the_librarys_parallel_threshold():
    """--help spells PARALLEL_FROM out (building the parser loads no Pinocchio): the two agree."""
    from identification.cli import compensate as command
    from identification.compensation import PARALLEL_FROM

    assert command.PARALLEL_FROM == PARALLEL_FROM


def test_targets_solved_in_forked_workers_get_the_same_commands_in_the_same_order():
    """``workers`` splits the targets into chunks solved in forked processes: each target's
    solve is the serial one, so the commands are equal bit for bit, in the targets' order."""
    from identification.compensation import PARALLEL_FROM

    calibrated, nominal = _predictors()
    targets = _targets(PARALLEL_FROM + 11, seed=8)
    serial = compensate(calibrated, nominal, targets, calibrated.lower_rad, calibrated.upper_rad)
    parallel = compensate(calibrated, nominal, targets, calibrated.lower_rad, calibrated.upper_rad, workers=2)
    assert serial.reachable.all()
    np.testing.assert_array_equal(parallel.q_rad, serial.q_rad)
    np.testing.assert_array_equal(parallel.nominal_q_rad, serial.nominal_q_rad)
    np.testing.assert_array_equal(parallel.residual_mm, serial.residual_mm)


FORK_AFTER_OPENCV = """
import numpy as np, cv2
cv2.setNumThreads(4)
cv2.GaussianBlur(np.zeros((2000, 2000), np.float32), (31, 31), 5)  # OpenCV's thread pool is up
from identification.compensation import PARALLEL_FROM, compensate
from tests.test_compensation import _predictors, _targets
calibrated, nominal = _predictors()
targets = _targets(2 * PARALLEL_FROM, seed=8)
serial, parallel = (compensate(calibrated, nominal, targets, calibrated.lower_rad, calibrated.upper_rad,
                               workers=w) for w in (1, 2))
assert np.array_equal(parallel.q_rad, serial.q_rad) and serial.reachable.all()
print("same")
"""


def test_workers_forked_after_opencv_started_its_threads_finish_with_the_serial_commands():
    """The workers are forked (compensation.START_METHOD: a spawn costs seconds of imports a
    worker): a fork copies every lock of the parent, held or not, and detect's forked workers
    deadlocked in OpenCV. Compensation's never call it: forked from a process whose OpenCV
    pool runs, they end within the timeout with the serial commands."""
    pytest.importorskip("cv2")
    from .conftest import REPO

    proc = subprocess.run([sys.executable, "-c", FORK_AFTER_OPENCV], cwd=REPO, capture_output=True, text=True,
                          timeout=300, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert proc.returncode == 0 and proc.stdout.strip() == "same", proc.stderr


def test_compensate_on_a_terminal_shows_its_stage_and_its_progress_while_workers_solve(tmp_path):
    """On a terminal (a pseudo-terminal here) a run prints ``compensating N targets`` and
    then a target count, while the targets are solved in two worker processes; the commands
    written are every target's. The progress delay is 0 (TA40_CALIB_PROGRESS_DELAY_S): the
    lines do not depend on how long the run takes."""
    import pty

    from identification.compensation import PARALLEL_FROM

    directory = _record().write(tmp_path / "cal")
    count = 2 * PARALLEL_FROM
    targets = _targets(count, seed=9)
    path = tmp_path / "targets.csv"
    path.write_text("x,y,z\n" + "".join(",".join(map(repr, t)) + "\n" for t in targets.tolist()))
    out = tmp_path / "commands.csv"
    leader, follower = pty.openpty()
    command = ["compensate", str(directory), str(path), "--out", str(out), "--workers", "2"]
    env = {**os.environ, "TA40_CALIB_PROGRESS_DELAY_S": "0"}
    proc = subprocess.Popen([sys.executable, "-m", "identification.cli", *command], stderr=follower,
                            stdout=subprocess.PIPE, text=True, env=env)
    os.close(follower)
    seen = b""
    while True:
        try:
            chunk = os.read(leader, 4096)
        except OSError:  # the command ended: the terminal is closed
            break
        if not chunk:
            break
        seen += chunk
    stdout, _ = proc.communicate(timeout=120)
    os.close(leader)
    assert proc.returncode == 0, seen
    text = seen.decode()
    assert "ta40-calib compensate: [" in text and f"compensating {count} targets" in text, text
    assert f" of {count} targets" in text.split(f"compensating {count} targets")[1], text  # from the workers
    assert f"{count} targets, {count} reachable" in stdout

