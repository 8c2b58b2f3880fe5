"""Nothing hangs (issue 19, item 6): rehearse ends its workers on Ctrl-C and SIGTERM, every size
option has a bound refused in one line before anything is allocated, and --scheduler is an
address, tried for a set time."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from identification import rehearsal
from identification.cli import args as cli_args
from identification.cli import main

from .test_bad_input import INTERRUPTS, _as_at_a_terminal


@pytest.fixture(scope="module")
def poses(tmp_path_factory) -> Path:
    """30 planned poses of the TA-40: enough to determine its 25 parameters."""
    path = tmp_path_factory.mktemp("poses") / "poses.csv"
    assert main(["plan", "--poses", "30", "--candidates", "300", "--out", str(path)]) == 0
    return path


def _refused(capsys, argv) -> str:
    """The one line of a command line refused with exit status 2."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as stop:  # argparse
        code = stop.code
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    return err


BOUNDS = [  # (argv, the option, its bound)
    (["export-dh", "cal", "--out", "d.json", "--configurations", "100000000"], "--configurations", "100,000"),
    (["verify", "--configurations", "100000000"], "--configurations", "100,000"),
    (["plan", "--poses", "10", "--out", "p.csv", "--candidates", "1000000000"], "--candidates", "100,000"),
    (["plan", "--poses", "1000000", "--out", "p.csv"], "--poses", "10,000"),
    (["rehearse", "p.csv", "--trials", "10000000"], "--trials", "10,000"),
    (["rehearse", "p.csv", "--workers", "100000"], "--workers", "256"),
    (["simulate", "--out", "s", "--poses", "1000000000"], "--poses", "1,000,000"),
    (["simulate", "--out", "s", "--heldout", "1000000000"], "--heldout", "1,000,000"),
    (["simulate", "--out", "s", "--circle-points", "1000000000"], "--circle-points", "10,000"),
    (["demo", "--poses", "1000000000"], "--poses", "1,000,000"),
    (["iso9283", "cal", "--truth", "t.json", "--cycles", "1000000000"], "--cycles", "10,000"),
    (["parameters", "--reflectors", "1000000"], "--reflectors", "100"),
    (["parameters", "--planes", "1000000"], "--planes", "100"),
    (["calibrate", "d.csv", "--out", "c", "--cv-folds", "1000000"], "--cv-folds", "100"),
]


@pytest.mark.parametrize("argv, option, bound", BOUNDS, ids=[f"{a[0]} {o}" for a, o, _ in BOUNDS])
def test_every_size_option_has_a_bound_refused_in_one_line(capsys, tmp_path, monkeypatch, argv, option,
                                                           bound):
    """export-dh --configurations 100000000 took 17 GB and did not answer SIGINT."""
    from identification.cli import _parser

    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as stop:  # parsed only: a lost bound must not run the command
        _parser().parse_args([str(a) for a in argv])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and len(err.strip().splitlines()) == 1, err
    assert option in err and f"at most {bound}" in err
    assert list(tmp_path.iterdir()) == []


def test_a_pose_file_beyond_the_bound_is_refused_in_one_line(capsys, tmp_path, monkeypatch, poses):
    """accuracy and rehearse build a block of the information matrix per pose: the file's size is
    bounded too (here at 29 poses, the bound lowered so that the test file stays small)."""
    monkeypatch.setattr(cli_args, "MAX_POSE_ROWS", 29)
    for argv in (["accuracy", poses], ["rehearse", poses, "--trials", "1"]):
        err = _refused(capsys, argv)
        assert str(poses) in err and "30 poses; at most 29" in err


def test_the_scheduler_is_an_address(capsys, poses):
    """--scheduler notaurl was a traceback after 21 s."""
    err = _refused(capsys, ["rehearse", poses, "--scheduler", "notaurl"])
    assert "--scheduler" in err and "tcp://HOST:PORT" in err and "notaurl" in err
    err = _refused(capsys, ["rehearse", poses, "--scheduler", "tcp://localhost:99999"])
    assert "port 1-65535" in err


def test_a_scheduler_nobody_listens_at_is_one_line_after_the_set_timeout(capsys, poses):
    pytest.importorskip("dask.distributed")
    err = _refused(capsys, ["rehearse", poses, "--trials", "2", "--scheduler", "tcp://127.0.0.1:1"])
    assert "cannot reach the Dask scheduler at tcp://127.0.0.1:1" in err
    assert f"within {rehearsal.CONNECT_TIMEOUT_S:g} s" in err


WHERE_IT_WAS = {**os.environ, "PYTHONFAULTHANDLER": "1"}
"""A child's environment: on SIGABRT it prints every thread's stack before it dies, even one
stuck in a C call (``faulthandler``), so that a run deaf to a signal says where it was."""


def _answer(proc: subprocess.Popen, timeout_s: float) -> tuple[str, str]:
    """``proc``'s output once it ends within ``timeout_s``; a run still going then fails the test
    with the stack of each of its threads at that moment."""
    try:
        return proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        workers = _children(proc.pid)  # they hold its pipes open: killed, or the reading never ends
        proc.send_signal(signal.SIGABRT)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=10)
        for pid in [proc.pid, *workers]:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
        _, err = proc.communicate(timeout=10)
        pytest.fail(f"no answer {timeout_s:g} s after the signal; where it was:\n{err[-4000:]}")


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _alive(pid: int) -> bool:
    """``pid`` runs (a zombie waiting for its parent does not)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="reads the process tree in /proc")
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_an_interrupted_rehearsal_ends_its_workers_at_once(poses, sig):
    """rehearse printed "interrupted; nothing was written" on Ctrl-C and then waited for every
    trial; its workers ran on after a SIGTERM. Signalled once its two workers run (a Ctrl-C at a
    terminal reaches the whole process group, a kill the main process only), it ends within a
    few seconds, its workers with it. 2,000 trials would take many minutes."""
    assert sig in INTERRUPTS
    proc = subprocess.Popen(
        [sys.executable, "-m", "identification.cli", "rehearse", str(poses), "--trials", "2000",
         "--workers", "2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=_as_at_a_terminal, start_new_session=True, env=WHERE_IT_WAS)
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 120
        while len(workers) < 2 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
            workers = _children(proc.pid)
        assert len(workers) == 2, proc.poll()
        time.sleep(0.5)  # the workers run their first trials
        if sig == signal.SIGINT:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
        out, err = _answer(proc, 10)
    finally:  # a test that failed: nothing of it left running
        for pid in [proc.pid, *workers]:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
        if proc.returncode is None:
            proc.communicate()
    assert proc.returncode == 130, err
    assert "interrupted; nothing was written" in err and "Traceback" not in err, err
    assert out == "" and not any(_alive(pid) for pid in workers)


@pytest.fixture(scope="module")
def calibration(tmp_path_factory) -> Path:
    """A calibration directory (demo), and 7,000 targets for compensate beside it: 2,000 out of
    reach first (each tries every start: a long run; the reachable ones take milliseconds)."""
    from .test_cli import run

    work = tmp_path_factory.mktemp("long")
    code, _, err = run("demo", "--out", work / "demo", "--poses", "40", "--heldout", "5")
    assert code == 0, err
    rows = (work / "demo" / "data" / "calibration.csv").read_text().splitlines()[2:]
    points = [",".join(row.split(",")[6:9]) for row in rows]
    (work / "targets.csv").write_text("x,y,z\n" + "\n".join(["9e4,0,0"] * 2000 + points * 125) + "\n")
    code, _, err = run("simulate", "--poses", "100000", "--heldout", "5", "--out", work / "big")
    assert code == 0, err
    joints = [",".join(row.split(",")[:6]) for row in
              (work / "big" / "calibration.csv").read_text().splitlines() if not row.startswith("#")]
    (work / "joints.csv").write_text("\n".join(joints) + "\n")  # its header q1..q6 included
    return work / "demo" / "calibration"


LONG_RUNS = {  # each takes far longer than the second it is given
    "plan": ["plan", "--poses", "500", "--candidates", "100000", "--out", "{out}.csv"],
    "compensate": ["compensate", "{calibration}", "{targets}", "--out", "{out}.csv"],
    "export-dh": ["export-dh", "{calibration}", "--configurations", "100000", "--out", "{out}.json"],
    "simulate": ["simulate", "--poses", "1000000", "--out", "{out}"],
    "demo": ["demo", "--poses", "1000000", "--out", "{out}"],
    "calibrate": ["calibrate", "{big}", "--out", "{out}"],
    "predict": ["predict", "{calibration}", "{joints}", "--interval", "0.95", "--out", "{out}.csv"],
    "accuracy": ["accuracy", "--calibration", "{calibration}", "--workspace", "{joints}"],
    "validate": ["validate", "{calibration}/calibrated.urdf", "{big}"],
}


def _catches_sigterm(pid: int) -> bool:
    """The command line's SIGTERM handler is installed, its run has begun (/proc's SigCgt)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("SigCgt:"):
            return bool(int(line.split()[1], 16) >> (signal.SIGTERM - 1) & 1)
    return False


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="reads /proc")
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
@pytest.mark.parametrize("command", sorted(LONG_RUNS))
def test_every_long_command_answers_a_signal_and_writes_nothing(calibration, tmp_path, command, sig):
    """Signalled a second into its work (once its handlers are in place), it ends with exit
    status 130, one line, and no output or temporary left, within a second or so (a blocking
    LAPACK call or a worker that ignored the signal would take the whole run: tens of seconds)."""
    work = calibration.parent.parent
    names = {"out": tmp_path / "out", "calibration": calibration, "targets": work / "targets.csv",
             "big": work / "big" / "calibration.csv", "joints": work / "joints.csv"}
    argv = [a.format(**names) for a in LONG_RUNS[command]]
    proc = subprocess.Popen([sys.executable, "-m", "identification.cli", *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=_as_at_a_terminal, env=WHERE_IT_WAS)
    try:
        deadline = time.monotonic() + 120
        while proc.poll() is None and not _catches_sigterm(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(1.0)
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(sig)
        signalled = time.monotonic()
        _, err = _answer(proc, 10)
        answered_s = time.monotonic() - signalled
    finally:
        if proc.returncode is None:
            proc.kill()
            proc.communicate()
    # a shell shows 130 for both; plan, now and then, ends by SIGINT itself after its message (open)
    assert proc.returncode in ((130, -signal.SIGINT) if sig == signal.SIGINT else (130,)), err
    assert err.strip().splitlines()[-1].endswith("interrupted; nothing was written")
    assert "Traceback" not in err
    assert list(tmp_path.iterdir()) == []
    # "within a second", with margin for a loaded CI machine; a run deaf to it takes 10 s or more
    assert answered_s < 4.0
