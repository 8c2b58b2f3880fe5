"""Long runs show progress on stderr (short ones do not), and library calls run with one
BLAS thread whatever the caller's setting (timings: benchmarks/bench_speed.py, bench_scale.py)."""

from __future__ import annotations

import io
import logging
from pathlib import Path

import pytest

from identification.kinematic_errors import ErrorModel
from identification.progress import ProgressHandler
from identification.simulation import simulate
from identification.workflow import calibrate_measurements
from ta40_pin import load_ta40

# --------------------------------------------------------------------------- progress


class FakeClock:
    def __init__(self):
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def _record(message: str, level: int = logging.INFO) -> logging.LogRecord:
    return logging.LogRecord("identification.test", level, __file__, 1, message, None, None)


def test_progress_is_silent_for_short_runs_then_one_line_per_stage():
    clock, stream = FakeClock(), io.StringIO()
    handler = ProgressHandler(stream, "ta40-calib calibrate", clock=clock)
    for t, message in ((0.1, "checking"), (0.5, "fitting"), (1.9, "writing")):
        clock.now = 100.0 + t
        handler.handle(_record(message))
    handler.idle()  # the run ended before 2 s: not a line
    handler.flush_pending()
    assert stream.getvalue() == ""

    clock, stream = FakeClock(), io.StringIO()
    handler = ProgressHandler(stream, "ta40-calib calibrate", clock=clock)
    clock.now = 100.5
    handler.handle(_record("fitting 25 parameters to 200000 poses"))
    clock.now = 102.0  # 2 s: the timer prints the stage under way
    handler.flush_pending()
    handler.flush_pending()  # once
    clock.now = 103.25
    handler.handle(_record("outliers: reweighting"))
    assert stream.getvalue().splitlines() == [
        "ta40-calib calibrate: [2.0 s] fitting 25 parameters to 200000 poses",
        "ta40-calib calibrate: [3.2 s] outliers: reweighting",
    ]


def test_solver_steps_give_at_most_one_line_per_interval():
    clock, stream = FakeClock(), io.StringIO()
    handler = ProgressHandler(stream, "p", clock=clock, delay_s=2.0, interval_s=5.0)
    for k in range(100):  # a step every 0.1 s from 2 s to 12 s
        clock.now = 102.0 + 0.1 * k
        handler.handle(_record(f"step {k}", logging.DEBUG))
    lines = stream.getvalue().splitlines()
    assert lines == ["p: [2.0 s] step 0", "p: [7.0 s] step 50"]


def test_the_command_line_shows_no_progress_for_a_short_run(tmp_path):
    from .test_cli import run

    assert run("simulate", "--out", tmp_path / "sim", "--poses", "60")[0] == 0
    code, _, err = run("calibrate", tmp_path / "sim" / "calibration.csv", "--out", tmp_path / "cal")
    assert code == 0 and "[" not in err and "s]" not in err


# --------------------------------------------------------------------------- BLAS threads


def test_library_calls_run_with_one_blas_thread_and_restore_the_callers(monkeypatch):
    from threadpoolctl import threadpool_info, threadpool_limits

    import identification.estimation as estimation

    seen: list[set[int]] = []
    solve = estimation.levenberg_marquardt

    def recording(*args, **kwargs):
        seen.append({pool["num_threads"] for pool in threadpool_info()})
        return solve(*args, **kwargs)

    monkeypatch.setattr(estimation, "levenberg_marquardt", recording)
    robot = load_ta40()
    experiment = simulate(ErrorModel(robot), 60, 1, noise_mm=0.05, seed=0)
    with threadpool_limits(limits=2):
        before = {pool["num_threads"] for pool in threadpool_info()}
        calibrate_measurements(robot, experiment.calibration, model="geometric")
        estimation.calibrate(ErrorModel(robot), experiment.calibration.q_rad,
                             experiment.calibration.positions_mm)
        after = {pool["num_threads"] for pool in threadpool_info()}
    assert seen and all(threads == {1} for threads in seen)
    assert before == after == {2}


_BLAS_CHILD = """
import json, sys
from identification.cli import main
status = main(sys.argv[1:])
skipped = "threadpoolctl" not in sys.modules  # the scope imports it the first time it limits
from threadpoolctl import threadpool_info
print(json.dumps({"status": status, "skipped": skipped,
                  "threads": sorted({pool["num_threads"] for pool in threadpool_info()})}))
"""


@pytest.mark.parametrize("openblas, skipped", [(None, True), ("2", False)])
def test_the_command_line_skips_threadpoolctl_only_where_every_pool_started_with_one_thread(
        tmp_path, openblas, skipped):
    """A command run in a fresh interpreter sets the BLAS variables to 1 before numpy loads:
    every pool is at one thread from the start, and the library's scope (threadpoolctl) is
    skipped; a variable the user set to 2 keeps the scope, which limits the fit to one thread."""
    import json
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    if openblas is not None:
        env["OPENBLAS_NUM_THREADS"] = openblas
    data = Path(__file__).resolve().parent.parent / "data" / "ur5_gts3800"
    args = ["calibrate", str(data / "calib.csv"), "--urdf", str(data / "robot.urdf"),
            "--out", str(tmp_path / "out"), "--model", "geometric"]
    proc = subprocess.run([sys.executable, "-c", _BLAS_CHILD, *args], capture_output=True, text=True,
                          timeout=300, env=env)
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["status"] == 0 and result["skipped"] is skipped, proc.stderr
    if skipped:
        assert result["threads"] == [1]


def test_the_progress_delay_comes_from_the_environment_when_it_is_set(monkeypatch):
    """TA40_CALIB_PROGRESS_DELAY_S=0 prints the first stage of a run that has just started
    (a test of the lines need not last 2 s); a value that is not a delay keeps the 2 s."""
    import io
    import logging
    import time

    from identification.progress import DELAY_S, progress_delay_s, progress_on_stderr

    log = logging.getLogger("identification.test")
    monkeypatch.setenv("TA40_CALIB_PROGRESS", "1")
    monkeypatch.setenv("TA40_CALIB_PROGRESS_DELAY_S", "0")
    stream = io.StringIO()
    with progress_on_stderr("p", start=time.monotonic(), stream=stream):
        log.info("a stage")
    assert "] a stage" in stream.getvalue()
    for text in ("", "soon", "-1", "inf", "nan"):
        monkeypatch.setenv("TA40_CALIB_PROGRESS_DELAY_S", text)
        assert progress_delay_s() == DELAY_S, text
    monkeypatch.setenv("TA40_CALIB_PROGRESS_DELAY_S", "0.5")
    assert progress_delay_s() == 0.5


def test_progress_lines_go_to_a_terminal_only(monkeypatch):
    """A captured stderr (a script, a test) never gets progress lines, however slow the run."""
    import io
    import logging

    from identification.progress import progress_on_stderr

    log = logging.getLogger("identification.test")
    monkeypatch.delenv("TA40_CALIB_PROGRESS", raising=False)
    stream = io.StringIO()
    with progress_on_stderr("p", start=0.0, stream=stream):  # started long ago: past the delay
        log.info("a stage")
    assert stream.getvalue() == ""
    monkeypatch.setenv("TA40_CALIB_PROGRESS", "1")
    with progress_on_stderr("p", start=0.0, stream=stream):
        log.info("a stage")
    assert "a stage" in stream.getvalue()
