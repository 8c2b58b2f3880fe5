"""Benchmark: cost of the identification Jacobian, and of ``ta40-calib calibrate`` end to end.

    python benchmarks/bench_speed.py [--n 10000] [--jacobian-repeats 7] [--repeats 3]
                                     [--sizes 100 1000 10000] [--skip-processes] [--skip-real]
                                     [--skip-threads] [--json-out PATH]

(a) **Jacobian per pose**, in-process, on the TA-40 at zero errors over ``--n`` random
    configurations: ``ErrorModel.evaluate`` (tool positions + 3x42 identification Jacobian;
    and with a point's 25 identifiable columns only, as a fit asks),
    ``ErrorModel.jacobian`` and ``ErrorModel.positions_mm``, against bare Pinocchio loops
    measured in the same run on the plain 6-joint model: one ``pin.computeFrameJacobian``
    per pose (it runs the forward kinematics itself), and ``forwardKinematics`` +
    ``updateFramePlacement`` + ``computeFrameJacobian``. For reference, the same single
    ``computeFrameJacobian`` loop on the error model's augmented model (a free-flyer per
    error frame: 48 velocity columns), whose numbers ``evaluate`` gives by array products
    over blocks of poses instead (:mod:`identification.chain_kinematics`). Best of
    ``--jacobian-repeats`` (interleaved across methods, garbage collector off),
    microseconds per pose and ratios.
(b) **End to end**: ``ta40-calib simulate --out DIR --poses N`` makes TA-40 files of each
    ``--sizes`` N (seed 0); then ``ta40-calib calibrate DIR/calibration.csv --out NEW_DIR``
    is timed from process start to exit (``subprocess.run`` inside ``time.perf_counter``),
    best of ``--repeats``; time per pose and the marginal cost per pose between sizes show
    how cost grows (solver evaluations, read from report.json, are listed: the cost per
    pose is only comparable at equal counts). Start-up references, timed the same way:
    ``python -c pass``, ``python -c "import pinocchio"``,
    ``python -c "import pinocchio, scipy.optimize"``, the same with ``scipy.linalg``, and
    ``ta40-calib --help``.
    One extra run of the smallest calibration under ``python -X importtime`` lists the
    slowest packages a calibration imports (not timed: importtime slows the process).
    Target: 1,000 poses under 1 s.
(c) **Real data** (``data/ur5_gts3800``, a UR5 measured with a laser tracker):
    ``ta40-calib calibrate calib.csv --urdf robot.urdf`` end to end (best of ``--repeats``),
    then ``ta40-calib validate OUT/calibrated.urdf valid.csv --json`` (timed the same way),
    whose held-out RMS after calibration is reported. Target: about 0.115 mm, calibration
    under 2 s.
(d) **The library as fast as the command line**, with every core loaded (one spinning
    Python process per core, started here and stopped at the end) and, for reference,
    idle: ``identification.calibrate_measurements`` on the real UR5 (calib.csv, 500 poses)
    called from Python, each variant in a fresh process (two rounds in rotated order),
    best of 2 x ``--repeats`` after a warm-up: *default threads, unscoped* (BLAS variables
    unset and the library's threadpoolctl scope disabled: what a Python caller got before),
    *default threads* (BLAS variables unset: what a caller gets now), and *CLI's compute*
    (``OPENBLAS_NUM_THREADS=1`` etc., as ``ta40-calib`` sets them before numpy loads).
    Ratios to the CLI's compute; the scope's target is 1.0x. ``--skip-threads`` skips it.

(e) **Issue 22, paired with the bare import**: ``calibrate`` of 1,000 simulated TA-40 poses
    (``ta40-calib simulate --poses 1000``, seed 0), default (``--model auto``) and
    ``--model geometric``, and ``plan --criterion o5 --poses 100`` of 5,000 candidates,
    each run right after ``python -c "import pinocchio, numpy"`` in the same loop: the
    median of ``--paired-repeats`` (5) times and of the ratios. Targets: 2x, 1.6x, 2 s.
(f) **Scaling**: one ``calibrate`` per ``--scaling-sizes`` N (1k, 10k, 100k) and model
    (geometric, default): wall time, peak RSS of that process (``os.wait4``'s rusage) and
    the log-log slope of time against N (all sizes; the two largest). ``--only-issue22``
    runs (e) and (f) alone. Their processes write bytecode (``PYTHONDONTWRITEBYTECODE``
    unset), as an installed package has.

The timed processes inherit this script's environment: run it under
``OPENBLAS_NUM_THREADS=1`` to time single-threaded BLAS (on a 2-core machine with other
work running, OpenBLAS threads slow the small least-squares solves several times over).
The 1-minute load average at the start and those variables are recorded in the JSON.

Every file is written under a new ``tempfile.mkdtemp()`` directory, removed at the end
(``--keep`` keeps it). Prints a table, then one JSON object, to stdout; ``--json-out`` also
writes the object to a file (``benchmarks/results/`` is ignored by git).
"""

from __future__ import annotations

import argparse
import gc
import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pinocchio as pin
from _common import emit, positive_int

from identification import ErrorModel, analytical_elimination
from ta40_pin import load_ta40

REPO = Path(__file__).resolve().parent.parent
UR5 = REPO / "data" / "ur5_gts3800"
THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
"""Recorded in the report: numpy's BLAS threads change the solver's time a lot on a small
machine (set them in the benchmark's environment; the timed processes inherit it)."""
TARGET_1000_POSES_S = 1.0
TARGET_UR5_S = 2.0
TARGET_UR5_RMS_MM = 0.115


# ---- (a) Jacobian per pose --------------------------------------------------------------
def _bare_jacobian(model: pin.Model, fid: int, q: np.ndarray) -> np.ndarray:
    data = model.createData()
    out = np.empty((len(q), 3, model.nv))
    for k, qk in enumerate(q):
        out[k] = pin.computeFrameJacobian(model, data, qk, fid, pin.LOCAL_WORLD_ALIGNED)[:3]
    return out


def _bare_fk_jacobian(model: pin.Model, fid: int, q: np.ndarray) -> np.ndarray:
    data = model.createData()
    position = np.empty((len(q), 3))
    out = np.empty((len(q), 3, model.nv))
    for k, qk in enumerate(q):
        pin.forwardKinematics(model, data, qk)
        position[k] = pin.updateFramePlacement(model, data, fid).translation
        out[k] = pin.computeFrameJacobian(model, data, qk, fid, pin.LOCAL_WORLD_ALIGNED)[:3]
    return out


def _timed_s(run: Callable[[np.ndarray], object], q: np.ndarray) -> float:
    """Wall time of one run, garbage collector off (as ``timeit`` does)."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        start = time.perf_counter()
        run(q)
        return time.perf_counter() - start
    finally:
        if enabled:
            gc.enable()


def augmented_configurations(em: ErrorModel, x: np.ndarray, q_chain: np.ndarray) -> np.ndarray:
    """The configurations (N, nq) of the error model's augmented Pinocchio model (private API)
    at errors ``x`` and chain joints ``q_chain``: what the per-pose evaluations loop over."""
    q_aug = np.tile(em._augmented_q(x), (len(q_chain), 1))
    q_aug[:, em._augmented[2]] = q_chain
    return q_aug


def bench_jacobian(n: int, repeats: int, seed: int) -> dict:
    robot = load_ta40()
    em = ErrorModel(robot)
    q_chain = em.random_configurations(n, seed)
    q_model = np.zeros((n, robot.model.nq))
    q_model[:, em.q_indices] = q_chain
    zeros = np.zeros(em.n_parameters)
    model, fid = robot.model, robot.tool_frame_id
    # The error model's augmented model: what ErrorModel.evaluate loops over (private API,
    # used here only to show how much of evaluate's time is Pinocchio itself).
    aug, aug_fid = em._augmented[0], em._augmented[1]
    identifiable = list(analytical_elimination(em, "point").indices)
    q_aug = augmented_configurations(em, zeros, q_chain)

    methods: dict[str, tuple[str, Callable[[np.ndarray], object], np.ndarray]] = {
        "bare_jacobian": ("pin.computeFrameJacobian (6 dof)",
                          lambda q: _bare_jacobian(model, fid, q), q_model),
        "bare_fk_jacobian": ("FK + updateFramePlacement + Jacobian",
                             lambda q: _bare_fk_jacobian(model, fid, q), q_model),
        "bare_augmented": (f"pin.computeFrameJacobian (augmented, nv={aug.nv})",
                           lambda q: _bare_jacobian(aug, aug_fid, q), q_aug),
        "evaluate": ("ErrorModel.evaluate (positions + J)", lambda q: em.evaluate(zeros, q), q_chain),
        "evaluate_identifiable": ("ErrorModel.evaluate, a point's identifiable columns (a fit's pass)",
                                  lambda q: em.evaluate(zeros, q, columns=identifiable), q_chain),
        "jacobian": ("ErrorModel.jacobian", lambda q: em.jacobian(zeros, q), q_chain),
        "positions_mm": ("ErrorModel.positions_mm", lambda q: em.positions_mm(zeros, q), q_chain),
    }
    for _, run, q in methods.values():
        run(q[:10])  # warm-up
    # Repeats interleaved across methods, so that a burst of load elsewhere on the machine
    # does not fall on one method's runs only; the best of each is reported.
    times: dict[str, list[float]] = {name: [] for name in methods}
    for _ in range(repeats):
        for name, (_, run, q) in methods.items():
            times[name].append(_timed_s(run, q))
    base1, base2 = min(times["bare_jacobian"]), min(times["bare_fk_jacobian"])
    return {
        "n_configurations": n,
        "repeats": repeats,
        "seed": seed,
        "results": {
            name: {
                "label": label,
                "us_per_pose": min(times[name]) / n * 1e6,
                "ratio_to_bare_jacobian": min(times[name]) / base1,
                "ratio_to_bare_fk_jacobian": min(times[name]) / base2,
                "all_repeats_us_per_pose": [t / n * 1e6 for t in times[name]],
            }
            for name, (label, _, _) in methods.items()
        },
    }


# ---- (b), (c) processes -----------------------------------------------------------------
def run_process(cmd: list[str], cwd: Path) -> tuple[float, subprocess.CompletedProcess]:
    """Wall time from start to exit of ``cmd``; a failure raises with its stderr."""
    start = time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    elapsed = time.perf_counter() - start
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited with {proc.returncode}:\n{proc.stderr}")
    return elapsed, proc


def best_process_s(make_cmd: Callable[[int], list[str]], cwd: Path, repeats: int
                   ) -> tuple[list[float], subprocess.CompletedProcess]:
    """Times of ``repeats`` runs of ``make_cmd(r)`` (r = 0, 1, ...) and the last process."""
    times, proc = [], None
    for r in range(repeats):
        elapsed, proc = run_process(make_cmd(r), cwd)
        times.append(elapsed)
    return times, proc


def top_imports(stderr: str, count: int = 8) -> list[dict]:
    """Slowest packages (names without a dot, at any nesting) from ``-X importtime`` output.

    Times are cumulative, so a package that imports another includes it.
    """
    rows = []
    for line in stderr.splitlines():
        if not line.startswith("import time:") or line.count("|") != 2:
            continue
        _, cumulative, name = line.split("|")
        name = name.strip()
        if "." in name or name.startswith("_") or not cumulative.strip().isdigit():
            continue  # a submodule, a private module, or the header
        rows.append({"module": name, "cumulative_s": int(cumulative) / 1e6})
    return sorted(rows, key=lambda r: -r["cumulative_s"])[:count]


def imported(stderr: str, module: str) -> bool:
    """Whether ``python -X importtime`` output shows ``module`` imported."""
    return any(line.startswith("import time:") and line.rsplit("|", 1)[-1].strip() == module
               for line in stderr.splitlines())


def bench_startup(python: str, cli: str, tmp: Path, repeats: int) -> dict:
    commands = {
        "python -c pass": [python, "-c", "pass"],
        'python -c "import pinocchio"': [python, "-c", "import pinocchio"],
        'python -c "import pinocchio, scipy.optimize"': [python, "-c", "import pinocchio, scipy.optimize"],
        'python -c "import pinocchio, scipy.linalg"': [python, "-c", "import pinocchio, scipy.linalg"],
        "ta40-calib --help": [cli, "--help"],
    }
    out = {}
    for label, cmd in commands.items():
        times, _ = best_process_s(lambda r, cmd=cmd: cmd, tmp, repeats)
        out[label] = {"best_s": min(times), "all_s": times}
    return out


def bench_end_to_end(python: str, cli: str, tmp: Path, sizes: list[int], repeats: int) -> dict:
    rows = {}
    for n in sizes:
        sim = tmp / f"sim_{n}"
        run_process([cli, "simulate", "--out", str(sim), "--poses", str(n), "--heldout", "10",
                     "--seed", "0"], tmp)
        data = str(sim / "calibration.csv")
        times, _ = best_process_s(
            lambda r, n=n, data=data: [cli, "calibrate", data, "--out", str(tmp / f"cal_{n}_{r}")],
            tmp, repeats)
        report = json.loads((tmp / f"cal_{n}_{repeats - 1}" / "report.json").read_text())
        rows[str(n)] = {
            "n_poses": n,
            "best_s": min(times),
            "all_s": times,
            "ms_per_pose": min(times) / n * 1e3,
            **_report_fields(report),
        }
    ordered = sorted(rows.values(), key=lambda r: r["n_poses"])
    for lo, hi in zip(ordered, ordered[1:]):
        hi["marginal_ms_per_pose"] = (hi["best_s"] - lo["best_s"]) / (hi["n_poses"] - lo["n_poses"]) * 1e3
    smallest = ordered[0]["n_poses"]
    proc = subprocess.run(
        [python, "-X", "importtime", "-m", "identification.cli", "calibrate",
         str(tmp / f"sim_{smallest}" / "calibration.csv"), "--out", str(tmp / "cal_importtime")],
        cwd=tmp, capture_output=True, text=True)
    return {
        "sizes": rows,
        "importtime_of_calibrate": {
            "n_poses": smallest,
            "returncode": proc.returncode,
            "top_level_imports": top_imports(proc.stderr),
            "scipy_imported": imported(proc.stderr, "scipy"),
            "scipy_optimize_imported": imported(proc.stderr, "scipy.optimize"),
            "scipy_linalg_imported": imported(proc.stderr, "scipy.linalg"),
        },
    }


def _report_fields(report: dict) -> dict:
    """What a benchmark row shows from report.json (keys missing in older versions: None)."""
    outliers = report.get("outliers")
    return {
        "iterations": report.get("iterations"),
        "converged": report.get("converged"),
        "rms_residual_mm": report.get("rms_residual_mm"),
        "solver_message": report.get("solver_message"),
        "n_outliers": None if outliers is None else len(outliers),
    }


def bench_real(cli: str, tmp: Path, repeats: int) -> dict:
    calib, valid, urdf = UR5 / "calib.csv", UR5 / "valid.csv", UR5 / "robot.urdf"
    cal_times, _ = best_process_s(
        lambda r: [cli, "calibrate", str(calib), "--urdf", str(urdf), "--out", str(tmp / f"ur5_{r}")],
        tmp, repeats)
    out = tmp / f"ur5_{repeats - 1}"
    val_times, proc = best_process_s(
        lambda r: [cli, "validate", str(out / "calibrated.urdf"), str(valid), "--json"], tmp, repeats)
    check = json.loads(proc.stdout)
    report = json.loads((out / "report.json").read_text())
    return {
        "calibrate_best_s": min(cal_times),
        "calibrate_all_s": cal_times,
        "validate_best_s": min(val_times),
        "validate_all_s": val_times,
        "n_calibration_poses": report["n_poses"],
        "n_heldout_poses": check["n_poses"],
        **_report_fields(report),
        "heldout_rms_before_mm": check["before"]["rms_mm"],
        "heldout_rms_after_mm": check["after"]["rms_mm"],
        "heldout_max_after_mm": check["after"]["max_mm"],
    }


# ---- (d) BLAS threads: the library against the CLI's compute -----------------------------
_THREADS_CHILD = r"""
import contextlib, json, sys, time
if sys.argv[1] == "unscoped":  # the library's scope disabled: a caller before threadpoolctl
    import identification.threads
    identification.threads._limiter = contextlib.nullcontext
from threadpoolctl import threadpool_info
from identification import calibrate_measurements, load_robot, read_measurements
robot = load_robot(sys.argv[2])
data = read_measurements(sys.argv[3], 6)
calibrate_measurements(robot, data)  # warm-up
times = []
for _ in range(int(sys.argv[4])):
    start = time.perf_counter()
    calibrate_measurements(robot, data)
    times.append(time.perf_counter() - start)
print(json.dumps({"times_s": times, "blas_threads_outside": sorted(
    {p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"})}))
"""

THREAD_MODES = {
    "unscoped": "API, default threads, unscoped (before)",
    "default": "API, default threads (library scope)",
    "cli": "CLI's compute (OPENBLAS_NUM_THREADS=1)",
}


def _spin() -> None:
    while True:
        pass


def _time_mode(mode: str, repeats: int) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARIABLES}
    if mode == "cli":
        env.update({var: "1" for var in THREAD_VARIABLES})
    args = [sys.executable, "-c", _THREADS_CHILD, "unscoped" if mode == "unscoped" else "scoped",
            str(UR5 / "robot.urdf"), str(UR5 / "calib.csv"), str(repeats)]
    proc = subprocess.run(args, cwd=REPO, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"timing {mode} failed:\n{proc.stderr}")
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    return {"label": THREAD_MODES[mode], "best_s": min(result["times_s"]), **result}


def bench_threads(repeats: int) -> dict:
    """The three variants idle, then with one spinning process per core (interleaved)."""
    import multiprocessing

    out: dict = {"cpus": os.cpu_count()}
    for load in ("idle", "every_core_busy"):
        busy = []
        if load == "every_core_busy":
            context = multiprocessing.get_context("fork")
            busy = [context.Process(target=_spin, daemon=True) for _ in range(os.cpu_count() or 1)]
            for process in busy:
                process.start()
        try:  # two rounds in rotated order, so that a burst of load elsewhere hits all modes
            runs = [(mode, _time_mode(mode, repeats)) for turn in range(2)
                    for mode in list(THREAD_MODES)[turn:] + list(THREAD_MODES)[:turn]]
        finally:
            for process in busy:
                process.terminate()
                process.join()
        rows = {}
        for mode, run in runs:
            row = rows.setdefault(mode, {**run, "times_s": []})
            row["times_s"] += run["times_s"]
            row["best_s"] = min(row["times_s"])
        cli = rows["cli"]["best_s"]
        for row in rows.values():
            row["ratio_to_cli"] = row["best_s"] / cli
        out[load] = rows
    return out


# ---- (e), (f) issue 22: paired with the bare import, and the scaling in N -----------------
BASELINE_IMPORT = 'python -c "import pinocchio, numpy"'
PLAN_O5 = "plan o5 100 of 5000"
TARGET_RATIO = {"auto": 2.0, "geometric": 1.6, PLAN_O5: 2.0 / 0.243}
"""Issue 22: calibrate 1,000 poses within these multiples of the bare import; plan
--criterion o5, 100 of 5,000 candidates, under 2 s (at the issue's 0.243 s import)."""


def run_measured(cmd: list[str], cwd: Path) -> tuple[float, float, float]:
    """(wall s, peak RSS MB, CPU s: user + system) of one process (``os.wait4``: that
    process alone; the CPU time depends less on the other work on the machine)."""
    start = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - start
    stderr = proc.stderr.read().decode() if proc.stderr else ""
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{stderr}")
    return wall, usage.ru_maxrss / 1024, usage.ru_utime + usage.ru_stime  # Linux: kB


def _calibrate_cmd(python: str, data: Path, out: Path, model: str) -> list[str]:
    return [python, "-m", "identification.cli", "calibrate", str(data), "--out", str(out),
            "--model", model, "--force"]


def bench_paired(python: str, tmp: Path, n_poses: int, repeats: int) -> dict:
    """``calibrate`` of ``n_poses`` poses, default and geometric, each run right after the
    bare import (median of ``repeats`` pairs, and the median of the ratios)."""
    data = _simulated(python, tmp, n_poses)
    baseline = [python, "-c", "import pinocchio, numpy"]
    out: dict = {"n_poses": n_poses, "repeats": repeats, "baseline": BASELINE_IMPORT}
    plan = [python, "-m", "identification.cli", "plan", "--poses", "100", "--criterion", "o5",
            "--out", str(tmp / "plan.csv"), "--force"]
    for model in ("auto", "geometric", PLAN_O5):
        cmd = plan if model == PLAN_O5 else _calibrate_cmd(python, data, tmp / f"paired_{model}", model)
        run_measured(cmd, tmp)  # warm-up (bytecode, page cache)
        pairs = [(run_measured(baseline, tmp), run_measured(cmd, tmp)) for _ in range(repeats)]
        out[model] = {
            "median_s": float(np.median([c[0] for _, c in pairs])),
            "median_baseline_s": float(np.median([b[0] for b, _ in pairs])),
            "median_ratio": float(np.median([c[0] / b[0] for b, c in pairs])),
            "median_cpu_s": float(np.median([c[2] for _, c in pairs])),
            "median_baseline_cpu_s": float(np.median([b[2] for b, _ in pairs])),
            "median_cpu_ratio": float(np.median([c[2] / b[2] for b, c in pairs])),
            "pairs_wall_s": [(b[0], c[0]) for b, c in pairs],
            "target_ratio": TARGET_RATIO[model],
        }
    return out


def _simulated(python: str, tmp: Path, n_poses: int) -> Path:
    """``ta40-calib simulate --poses n_poses`` (seed 0), made once per run."""
    sim = tmp / f"sim_{n_poses}"
    if not sim.exists():
        run_process([python, "-m", "identification.cli", "simulate", "--out", str(sim), "--poses",
                     str(n_poses), "--seed", "0"], tmp)
    return sim / "calibration.csv"


def bench_scaling(python: str, tmp: Path, sizes: list[int]) -> dict:
    """One ``calibrate`` per size and model: wall time, peak RSS, and the log-log slope of
    time against N (over all sizes, and between the two largest)."""
    rows: dict = {"geometric": {}, "auto": {}}
    for n in sizes:
        data = _simulated(python, tmp, n)
        for model in rows:
            wall, peak, cpu = run_measured(_calibrate_cmd(python, data, tmp / f"scale_{model}", model), tmp)
            rows[model][str(n)] = {"n_poses": n, "wall_s": wall, "cpu_s": cpu, "peak_rss_mb": peak}
    out: dict = {"sizes": sizes, "models": rows}
    for model, by_n in rows.items():
        n = np.log([r["n_poses"] for r in by_n.values()])
        for kind in ("wall", "cpu"):
            t = np.log([r[f"{kind}_s"] for r in by_n.values()])
            if len(n) >= 2:
                out[f"{model}_{kind}_loglog_slope"] = float(np.polyfit(n, t, 1)[0])
                out[f"{model}_{kind}_loglog_slope_largest_two"] = float((t[-1] - t[-2]) / (n[-1] - n[-2]))
    return out


def bench_report_view(python: str, tmp: Path, repeats: int, large_poses: int = 0) -> dict:
    """(g) ``report --force`` and ``view --no-serve --force`` of the shared UR5's 500 poses
    (calibrated once, by default), ``rehearse`` of 100 trials of ``plan --poses 30`` (default
    workers: one per core), and ``report --force`` of ``large_poses`` simulated TA-40
    poses (geometric; 0: not run): median wall and CPU s of ``repeats`` runs after a warm-up.
    ``report --force`` rewrites the scene too (DIR/scene.html, as ``view --no-serve``)."""
    out = tmp / "ur5_report"
    run_process([python, "-m", "identification.cli", "calibrate", str(UR5 / "calib.csv"), "--urdf",
                 str(UR5 / "robot.urdf"), "--out", str(out), "--force"], tmp)
    result: dict = {"n_poses": 500, "repeats": repeats, "load_1min_at_start": os.getloadavg()[0]}
    for command in ("report", "view"):
        cmd = [python, "-m", "identification.cli", command, str(out), "--force"]
        cmd += ["--no-serve"] if command == "view" else []
        result[command] = _median_runs(cmd, tmp, repeats, TARGET_REPORT_VIEW_S[command])
    plan = tmp / "rehearse_plan.csv"
    run_process([python, "-m", "identification.cli", "plan", "--poses", "30", "--out", str(plan),
                 "--force"], tmp)
    result["rehearse"] = {"n_trials": REHEARSE_TRIALS, **_median_runs(
        [python, "-m", "identification.cli", "rehearse", str(plan), "--trials", str(REHEARSE_TRIALS)],
        tmp, repeats, TARGET_REHEARSE_S)}
    if large_poses:
        large = tmp / f"report_{large_poses}"
        run_process(_calibrate_cmd(python, _simulated(python, tmp, large_poses), large, "geometric"), tmp)
        cmd = [python, "-m", "identification.cli", "report", str(large), "--force"]
        result["report_large"] = {"n_poses": large_poses,
                                  **_median_runs(cmd, tmp, repeats, TARGET_REPORT_LARGE_S)}
    result["load_1min_at_end"] = os.getloadavg()[0]  # wall times grow with it: 2 cores shared
    return result


def _median_runs(cmd: list[str], tmp: Path, repeats: int, target_s: float) -> dict:
    """Median wall and CPU s and peak RSS of ``repeats`` runs of ``cmd`` after a warm-up."""
    run_measured(cmd, tmp)  # warm-up
    runs = [run_measured(cmd, tmp) for _ in range(repeats)]
    return {"median_s": float(np.median([r[0] for r in runs])),
            "median_cpu_s": float(np.median([r[2] for r in runs])),
            "peak_rss_mb": float(max(r[1] for r in runs)), "target_s": target_s}


TARGET_REPORT_VIEW_S = {"report": 1.5, "view": 1.0}
"""Issue 22: the 500-pose report under 1.5 s, ``view --no-serve`` under 1 s."""
TARGET_REPORT_LARGE_S = 5.0
"""Issue 22: the report of 100,000 poses under 5 s."""
REHEARSE_TRIALS = 100
TARGET_REHEARSE_S = 5.0
"""Issue 22: ``rehearse`` of 100 trials (of ``plan --poses 30``, default workers) under 5 s on 2 cores."""


def run_issue22(args: argparse.Namespace, report: dict) -> None:
    """(e) and (f) into ``report``, in a temporary directory of their own. The timed
    processes write bytecode (``PYTHONDONTWRITEBYTECODE`` unset), as an installed package has."""
    tmp = Path(tempfile.mkdtemp(prefix="ta40-bench-issue22-"))
    os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
    try:
        report["report_view"] = bench_report_view(sys.executable, tmp, args.paired_repeats, args.report_poses)
        if args.only_report_view:
            return
        report["paired"] = bench_paired(sys.executable, tmp, 1000, args.paired_repeats)
        if args.scaling_sizes:
            report["scaling"] = bench_scaling(sys.executable, tmp, sorted(args.scaling_sizes))
    finally:
        if not args.keep:
            shutil.rmtree(tmp, ignore_errors=True)


def format_issue22(report: dict) -> list[str]:
    lines = []
    if "report_view" in report:
        g = report["report_view"]
        start, end = (g.get(f"load_1min_at_{at}", float("nan")) for at in ("start", "end"))
        load = f"load {start:.1f}-{end:.1f}"
        lines += ["", f"(g) report and view of the shared UR5 ({g['n_poses']} poses), rehearse, "
                      f"median of {g['repeats']}: wall s, CPU s (children included), peak RSS MB; {load}"]
        for command in ("report", "view", "rehearse", "report_large"):
            if command not in g:
                continue
            r = g[command]
            label = {"report_large": f"report {r.get('n_poses')}",
                     "rehearse": f"rehearse {r.get('n_trials')}"}.get(command, command)
            met = "met" if r["median_s"] < r["target_s"] else "MISSED"
            lines.append(f"{label:<13} {r['median_s']:7.3f} {r['median_cpu_s']:7.3f} "
                         f"{r['peak_rss_mb']:5.0f}  target < {r['target_s']:g} s {met} (wall)")
    if "paired" in report:
        p = report["paired"]
        lines += ["", f"(e) calibrate {p['n_poses']} TA-40 poses, each run paired with "
                      f"{p['baseline']}, median of {p['repeats']}",
                  f"{'command':<20} {'wall s':>7} {'import':>7} {'ratio':>6} {'CPU s':>6} {'import':>7} "
                  f"{'ratio':>6} {'target':>7}"]
        for model in ("auto", "geometric", PLAN_O5):
            r = p[model]
            met = "met" if r["median_ratio"] <= r["target_ratio"] else "MISSED"
            lines.append(f"{model:<20} {r['median_s']:7.3f} {r['median_baseline_s']:7.3f} "
                         f"{r['median_ratio']:6.2f} {r['median_cpu_s']:6.3f} "
                         f"{r['median_baseline_cpu_s']:7.3f} {r['median_cpu_ratio']:6.2f} "
                         f"{r['target_ratio']:6.1f}x {met} (wall)")
    if "scaling" in report:
        s = report["scaling"]
        lines += ["", "(f) calibrate, one process per size: wall s, CPU s, peak RSS MB",
                  f"{'poses':>8} {'geometric':>10} {'CPU':>7} {'MB':>5} {'auto':>8} {'CPU':>7} {'MB':>5}"]
        for n in s["sizes"]:
            g, a = s["models"]["geometric"][str(n)], s["models"]["auto"][str(n)]
            lines.append(f"{n:>8} {g['wall_s']:10.3f} {g['cpu_s']:7.3f} {g['peak_rss_mb']:5.0f} "
                         f"{a['wall_s']:8.3f} {a['cpu_s']:7.3f} {a['peak_rss_mb']:5.0f}")
        for model in ("geometric", "auto"):
            if f"{model}_wall_loglog_slope" in s:
                lines.append(f"log-log slope of time against N, {model}: wall "
                             f"{s[f'{model}_wall_loglog_slope']:.2f}, "
                             f"CPU {s[f'{model}_cpu_loglog_slope']:.2f} (two largest sizes: wall "
                             f"{s[f'{model}_wall_loglog_slope_largest_two']:.2f}, CPU "
                             f"{s[f'{model}_cpu_loglog_slope_largest_two']:.2f})")
    return lines


# ---- report -----------------------------------------------------------------------------
def _source_state() -> dict:
    """Which code was timed: HEAD (read-only git query) and a hash of the solver's files."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True,
                              text=True, timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        head = None
    hashes = {}
    for name in ("estimation.py", "solver.py"):
        path = REPO / "identification" / name
        if path.exists():
            hashes[name] = hashlib.sha256(path.read_bytes()).hexdigest()[:12]
    return {"git_head": head, "sha256_12": hashes}


def format_table(report: dict) -> str:
    lines = []
    a = report.get("jacobian", {"n_configurations": 0, "repeats": 0, "results": {}})
    if a["results"]:
        lines += [f"(a) identification Jacobian, TA-40 at zero errors: N = {a['n_configurations']}, "
                  f"best of {a['repeats']}",
                  f"{'method':<44} {'us/pose':>8} {'x Jac':>7} {'x FK+Jac':>9}"]
    for r in a["results"].values():
        lines.append(f"{r['label']:<44} {r['us_per_pose']:8.2f} {r['ratio_to_bare_jacobian']:7.2f} "
                     f"{r['ratio_to_bare_fk_jacobian']:9.2f}")
    if "startup" in report:
        lines += ["", f"(b) start-up references, process start to exit, best of {report['repeats']}"]
        for label, r in report["startup"].items():
            lines.append(f"{label:<46} {r['best_s']:7.3f} s")
    if "end_to_end" in report:
        e = report["end_to_end"]
        lines += [
            "",
            f"(b) ta40-calib calibrate, simulated TA-40, process start to exit, best of {report['repeats']}",
            f"{'poses':>6} {'time s':>8} {'ms/pose':>8} {'marginal':>9} {'iters':>6} {'outliers':>8}"
            "  converged",
        ]
        for r in sorted(e["sizes"].values(), key=lambda r: r["n_poses"]):
            marginal = f"{r['marginal_ms_per_pose']:9.3f}" if "marginal_ms_per_pose" in r else f"{'':>9}"
            lines.append(f"{r['n_poses']:>6} {r['best_s']:8.3f} {r['ms_per_pose']:8.3f} {marginal} "
                         f"{r['iterations']!s:>6} {r['n_outliers']!s:>8}  {r['converged']}")
        one_k = e["sizes"].get("1000")
        if one_k:
            ok = one_k["best_s"] < TARGET_1000_POSES_S
            lines.append(f"target: 1,000 poses under {TARGET_1000_POSES_S:g} s: "
                         f"{'met' if ok else 'MISSED'} ({one_k['best_s']:.3f} s)")
        imp = e["importtime_of_calibrate"]
        lines.append(f"slowest packages imported by a {imp['n_poses']}-pose calibrate "
                     f"(python -X importtime; scipy.optimize imported: {imp['scipy_optimize_imported']}, "
                     f"scipy.linalg: {imp['scipy_linalg_imported']}):")
        for r in imp["top_level_imports"][:5]:
            lines.append(f"  {r['module']:<40} {r['cumulative_s']:7.3f} s")
    if "real" in report:
        r = report["real"]
        ok = r["calibrate_best_s"] < TARGET_UR5_S
        lines += [
            "",
            f"(c) real UR5 (data/ur5_gts3800), best of {report['repeats']}",
            f"calibrate ({r['n_calibration_poses']} poses): {r['calibrate_best_s']:.3f} s, "
            f"{r['iterations']} solver iterations, {r['n_outliers']} outliers left out, "
            f"converged {r['converged']}; "
            f"validate: {r['validate_best_s']:.3f} s",
            f"held-out ({r['n_heldout_poses']} poses) RMS: before {r['heldout_rms_before_mm']:.4f} mm, "
            f"after {r['heldout_rms_after_mm']:.4f} mm (max {r['heldout_max_after_mm']:.4f} mm)",
            f"target: ~{TARGET_UR5_RMS_MM} mm in under {TARGET_UR5_S:g} s: "
            f"{'met' if ok and r['heldout_rms_after_mm'] < 1.05 * TARGET_UR5_RMS_MM else 'MISSED'}",
        ]
    if "threads" in report:
        t = report["threads"]
        lines += ["", f"(d) calibrate_measurements on the real UR5 from Python, best of "
                      f"{2 * report['repeats']} after a warm-up, {t['cpus']} cores",
                  f"{'variant':<44} {'idle s':>8} {'x CLI':>6} {'busy s':>8} {'x CLI':>6}"]
        for mode in THREAD_MODES:
            idle, busy = t["idle"][mode], t["every_core_busy"][mode]
            lines.append(f"{idle['label']:<44} {idle['best_s']:8.3f} {idle['ratio_to_cli']:6.2f} "
                         f"{busy['best_s']:8.3f} {busy['ratio_to_cli']:6.2f}")
        ratio = t["every_core_busy"]["default"]["ratio_to_cli"]
        lines.append(f"target: the API with default threads as fast as the CLI with every core busy: "
                     f"{'met' if ratio < 1.2 else 'MISSED'} ({ratio:.2f}x; before the scope "
                     f"{t['every_core_busy']['unscoped']['ratio_to_cli']:.2f}x)")
    return "\n".join(lines + format_issue22(report))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=positive_int, default=10_000,
                        help="configurations for the Jacobian timings (default 10000)")
    parser.add_argument("--repeats", type=positive_int, default=3,
                        help="timed runs of everything; the best is reported (default 3)")
    parser.add_argument("--jacobian-repeats", type=positive_int, default=7,
                        help="timed runs of each method in (a); the best is reported (default 7)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the configurations")
    parser.add_argument("--sizes", type=positive_int, nargs="+", default=[100, 1000, 10_000],
                        help="poses of the simulated files (default 100 1000 10000)")
    parser.add_argument("--cli", default=str(Path(sys.executable).parent / "ta40-calib"),
                        help="the ta40-calib executable (default: next to this Python)")
    parser.add_argument("--skip-processes", action="store_true", help="skip parts (b) and (c)")
    parser.add_argument("--skip-real", action="store_true", help="skip part (c)")
    parser.add_argument("--skip-threads", action="store_true", help="skip part (d)")
    parser.add_argument("--paired-repeats", type=positive_int, default=5,
                        help="pairs (bare import, calibrate) in (e); the median is reported (default 5)")
    parser.add_argument("--scaling-sizes", type=positive_int, nargs="*", default=[1000, 10_000, 100_000],
                        help="poses of the scaling table (f) (default 1000 10000 100000; none skips it)")
    parser.add_argument("--only-issue22", action="store_true",
                        help="run (e), (f) and (g) only: skip (a) to (d)")
    parser.add_argument("--only-report-view", action="store_true",
                        help="with --only-issue22: run (g) only")
    parser.add_argument("--report-poses", type=int, default=100_000, metavar="N",
                        help="simulated poses of (g)'s large report (default 100000; 0 skips it)")
    parser.add_argument("--keep", action="store_true", help="keep the temporary directory")
    parser.add_argument("--json-out", type=Path, metavar="PATH",
                        help="also write the JSON object to PATH")
    args = parser.parse_args(argv)

    report: dict = {
        "benchmark": "speed",
        "repeats": args.repeats,
        "environment": {
            "python": platform.python_version(),
            "pinocchio": pin.__version__,
            "numpy": np.__version__,
            "machine": platform.machine(),
            "system": platform.system(),
            "cpus": os.cpu_count(),
            "load_average_1min_at_start": os.getloadavg()[0],
            "thread_variables": {v: os.environ.get(v) for v in THREAD_VARIABLES},
            **_source_state(),
        },
        "targets": {
            "calibrate_1000_poses_s": TARGET_1000_POSES_S,
            "ur5_calibrate_s": TARGET_UR5_S,
            "ur5_heldout_rms_mm": TARGET_UR5_RMS_MM,
        },
    }
    if not args.only_issue22:
        report["jacobian"] = bench_jacobian(args.n, args.jacobian_repeats, args.seed)
    if not args.skip_processes and not args.only_issue22:
        if not Path(args.cli).exists():
            parser.error(f"{args.cli} not found: pass the ta40-calib executable with --cli")
        tmp = Path(tempfile.mkdtemp(prefix="ta40-bench-speed-"))
        report["temporary_directory"] = str(tmp)
        try:
            run_process([sys.executable, "-c", "import identification.cli, pinocchio"], tmp)  # warm caches
            report["startup"] = bench_startup(sys.executable, args.cli, tmp, args.repeats)
            report["end_to_end"] = bench_end_to_end(sys.executable, args.cli, tmp, args.sizes,
                                                    args.repeats)
            if not args.skip_real:
                report["real"] = bench_real(args.cli, tmp, args.repeats)
        finally:
            if not args.keep:
                shutil.rmtree(tmp, ignore_errors=True)
    if not args.skip_threads and not args.only_issue22:
        report["threads"] = bench_threads(args.repeats)
    run_issue22(args, report)
    emit(report, format_table(report), args.json_out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
