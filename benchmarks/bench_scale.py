"""Benchmark: ``calibrate``, ``report`` and ``view`` end to end on a very large data set.

    python benchmarks/bench_scale.py [--poses 200000] [--seed 0] [--keep] [--json-out PATH]
    python benchmarks/bench_scale.py --sizes 1000 10000 100000 1000000 [--json-out PATH]

``ta40-calib simulate --poses N --heldout 10`` makes a TA-40 file of N poses (0.05 mm
noise); then, each as its own process, timed from start to exit:

1. ``ta40-calib calibrate DIR/calibration.csv --out OUT``;
2. ``ta40-calib report OUT`` (the HTML report, which writes the 3D scene first);
3. ``ta40-calib view OUT --no-serve`` (writes ``OUT/scene.html`` again).

For each: wall time, CPU time (user + system) and peak resident memory of the process
(``os.wait4``: the largest of it and the children it waited for, such as view's meshcat
server), its stderr lines (progress and warnings), and the sizes of the files it wrote.
The table states the targets of issue 9 and whether they are met:

* ``calibrate`` under 20 s and 1 GB, with progress on stderr (the run is over 2 s);
* ``report`` and ``view`` each under 30 s and 1 GB, the scene at most 2,000 poses and
  written once (the report's copy is a hard link to it, not a second file);
* report.json without per-pose data (they are in ``poses.csv``).

With ``--sizes``, the same three commands at each size (a new simulation each), then for
each command the log-log slope of wall time, CPU time and peak memory against N, between
consecutive sizes and fitted over all of them (1 is linear; peak memory includes the
interpreter's fixed ~100 MB, so its slope is below 1 at small N), with the targets of
issue 22: ``calibrate`` of 100,000 poses under 5 s and 1 GB, of 1,000,000 within 4 GB, and
no command whose time grows faster than linearly (slope between the two largest sizes at
most :data:`LINEAR_SLOPE`).

Wall times depend on the machine's load (other processes share the cores); CPU times
less so. Files go under a new temporary directory, removed at the end unless ``--keep``.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from _common import emit, environment, positive_int

TARGETS = {
    "calibrate_s": 20.0,
    "calibrate_peak_mb": 1000.0,
    "report_s": 30.0,
    "report_peak_mb": 1000.0,
    "view_s": 30.0,
    "view_peak_mb": 1000.0,
    "scene_max_poses": 2000,
}

ISSUE22 = {"calibrate_100k_s": 5.0, "calibrate_100k_peak_mb": 1000.0, "calibrate_1m_peak_mb": 4000.0}
LINEAR_SLOPE = 1.15
"""The largest log-log slope of time against N still called linear (timing noise: a
process that shares its cores varies by 10% from run to run)."""
STEPS = ("calibrate", "report", "view")
METRICS = ("wall_s", "cpu_s", "peak_rss_mb")


def run_measured(cmd: list[str], cwd: Path) -> dict:
    """Run ``cmd``; wall and CPU seconds, peak RSS (MB) and the output of the process."""
    start = time.perf_counter()
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        # stderr is a file here, not a terminal: ask for the progress lines a person would see
        proc = subprocess.Popen(cmd, cwd=cwd, stdout=out, stderr=err, text=True,
                                env={**os.environ, "TA40_CALIB_PROGRESS": "1"})
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - start
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        stdout, stderr = out.read(), err.read()
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited with {proc.returncode}:\n{stderr}")
    return {
        "command": " ".join(Path(c).name if i == 0 else c for i, c in enumerate(cmd)),
        "wall_s": wall,
        "cpu_s": usage.ru_utime + usage.ru_stime,
        "peak_rss_mb": usage.ru_maxrss / 1024,  # kB on Linux
        "stdout": stdout.splitlines(),
        "stderr": stderr.splitlines(),
    }


def sizes(directory: Path) -> dict[str, int]:
    """Bytes of every file under ``directory``, by relative path."""
    return {str(p.relative_to(directory)): p.stat().st_size
            for p in sorted(directory.rglob("*")) if p.is_file()}


def progress_lines(stderr: list[str]) -> list[str]:
    return [line for line in stderr if re.search(r": \[\d+\.\d s\] ", line)]


def bench(cli: str, poses: int, seed: int, tmp: Path) -> dict:
    sim, out = tmp / "sim", tmp / "out"
    runs = {
        "simulate": run_measured([cli, "simulate", "--out", str(sim), "--poses", str(poses),
                                  "--heldout", "10", "--seed", str(seed)], tmp),
        "calibrate": run_measured([cli, "calibrate", str(sim / "calibration.csv"), "--out", str(out)], tmp),
    }
    written = {"calibrate": sizes(out)}
    runs["report"] = run_measured([cli, "report", str(out)], tmp)
    written["report"] = {k: v for k, v in sizes(out).items() if k not in written["calibrate"]}
    scene, copy = out / "scene.html", out / "report" / "scene.html"
    scene_once = copy.exists() and os.path.samefile(scene, copy)
    runs["view"] = run_measured([cli, "view", str(out), "--no-serve"], tmp)
    written["view"] = {"scene.html": scene.stat().st_size}
    drawn = re.search(r"(\d+) poses(?: \((\d+) drawn\))?", " ".join(runs["view"]["stdout"]))
    scene_poses = int(drawn.group(2) or drawn.group(1)) if drawn else None
    report_json = (out / "report.json").read_text()
    return {
        "poses": poses,
        "seed": seed,
        "runs": runs,
        "files_bytes": written,
        "calibrate_progress_lines": progress_lines(runs["calibrate"]["stderr"]),
        "scene_poses_drawn": scene_poses,
        "scene_written_once": scene_once,
        "hard_links": ["report/scene.html"] if scene_once else [],
        "report_json_inline_poses": '"q_rad"' in report_json or '"residuals_mm"' in report_json,
    }


def verdicts(result: dict) -> dict[str, bool]:
    runs = result["runs"]
    return {
        "calibrate under 20 s": runs["calibrate"]["wall_s"] < TARGETS["calibrate_s"],
        "calibrate under 1 GB": runs["calibrate"]["peak_rss_mb"] < TARGETS["calibrate_peak_mb"],
        "calibrate shows progress (run over 2 s)": (runs["calibrate"]["wall_s"] <= 2.0
                                                    or bool(result["calibrate_progress_lines"])),
        "report under 30 s": runs["report"]["wall_s"] < TARGETS["report_s"],
        "report under 1 GB": runs["report"]["peak_rss_mb"] < TARGETS["report_peak_mb"],
        "view under 30 s": runs["view"]["wall_s"] < TARGETS["view_s"],
        "view under 1 GB": runs["view"]["peak_rss_mb"] < TARGETS["view_peak_mb"],
        "scene at most 2,000 poses": (result["scene_poses_drawn"] or 0) <= TARGETS["scene_max_poses"],
        "scene written once (report links it)": result["scene_written_once"],
        "report.json without per-pose data": not result["report_json_inline_poses"],
    }


def format_table(report: dict) -> str:
    r = report["result"]
    lines = [f"ta40-calib on {r['poses']} simulated TA-40 poses (seed {r['seed']}), one process each",
             f"{'command':<10} {'wall s':>8} {'CPU s':>8} {'peak MB':>8}  files written (MB)"]
    for name, run in r["runs"].items():
        files = r["files_bytes"].get(name, {})
        shown = ", ".join(f"{k} {v / 1e6:.3g}" + (" (hard link)" if k in r["hard_links"] else "")
                          for k, v in files.items() if v > 100_000 or k.endswith(".json"))
        lines.append(f"{name:<10} {run['wall_s']:8.2f} {run['cpu_s']:8.2f} "
                     f"{run['peak_rss_mb']:8.0f}  {shown}")
    lines += ["", "progress printed by calibrate (stderr):"]
    lines += [f"  {line}" for line in r["calibrate_progress_lines"]] or ["  (none)"]
    lines += ["", f"scene: {r['scene_poses_drawn']} poses drawn; targets (issue 9):"]
    for what, ok in report["verdicts"].items():
        lines.append(f"  {'met   ' if ok else 'MISSED'} {what}")
    return "\n".join(lines)


def loglog_slopes(n: list[int], values: list[float]) -> dict:
    """d log(value) / d log(N): between consecutive sizes, and fitted over all of them."""
    x, y = np.log(n), np.log(np.maximum(values, 1e-9))
    return {"between": [float((y[k + 1] - y[k]) / (x[k + 1] - x[k])) for k in range(len(x) - 1)],
            "fitted": float(np.polyfit(x, y, 1)[0]) if len(x) >= 2 else float("nan")}


def scaling(cli: str, sizes: list[int], seed: int, tmp: Path, keep: bool) -> dict:
    """:func:`bench` at each size (its own directory, removed after unless ``keep``) and the
    slopes of every command's time and memory against N."""
    results = []
    for n in sizes:
        where = tmp / f"n{n}"
        where.mkdir()
        results.append(bench(cli, n, seed, where))
        if not keep:
            shutil.rmtree(where, ignore_errors=True)
    slopes = {step: {metric: loglog_slopes(sizes, [r["runs"][step][metric] for r in results])
                     for metric in METRICS} for step in STEPS}
    return {"sizes": sizes, "results": results, "slopes": slopes}


def scaling_verdicts(report: dict) -> dict[str, bool]:
    """Issue 22's targets, for the sizes that were run."""
    by_n = {r["poses"]: r["runs"]["calibrate"] for r in report["results"]}
    out = {}
    if 100_000 in by_n:
        run = by_n[100_000]
        out["calibrate 100,000 poses under 5 s"] = run["wall_s"] < ISSUE22["calibrate_100k_s"]
        out["calibrate 100,000 poses under 1 GB"] = run["peak_rss_mb"] < ISSUE22["calibrate_100k_peak_mb"]
    if 1_000_000 in by_n:
        run = by_n[1_000_000]
        out["calibrate 1,000,000 poses within 4 GB"] = run["peak_rss_mb"] < ISSUE22["calibrate_1m_peak_mb"]
    for step, by_metric in report["slopes"].items():
        for metric in ("wall_s", "cpu_s"):
            between = by_metric[metric]["between"]
            if between:
                out[f"{step} {metric[:-2]} time at most linear in N (two largest sizes)"] = (
                    between[-1] <= LINEAR_SLOPE)
    return out


def format_scaling(report: dict) -> str:
    s = report["result"]
    lines = [f"ta40-calib on simulated TA-40 poses (seed {report['seed']}), one process per command and size",
             f"{'command':<10} {'poses':>9} {'wall s':>8} {'CPU s':>8} {'peak MB':>8}"]
    for step in STEPS:
        for r in s["results"]:
            run = r["runs"][step]
            lines.append(f"{step:<10} {r['poses']:>9} {run['wall_s']:8.2f} {run['cpu_s']:8.2f} "
                         f"{run['peak_rss_mb']:8.0f}")
    lines += ["", "log-log slope against N (between consecutive sizes; fitted over all):"]
    for step, by_metric in s["slopes"].items():
        for metric, slope in by_metric.items():
            between = ", ".join(f"{b:.2f}" for b in slope["between"])
            lines.append(f"  {step:<10} {metric:<12} {between}; fitted {slope['fitted']:.2f}")
    lines += ["", "targets (issue 22):"]
    lines += [f"  {'met   ' if ok else 'MISSED'} {what}" for what, ok in report["verdicts"].items()]
    return "\n".join(lines)


def run_and_emit(args: argparse.Namespace, name: str, work: Callable[[Path], dict],
                 judge: Callable[[dict], dict[str, bool]], targets: dict,
                 table: Callable[[dict], str]) -> int:
    """``work`` in a new temporary directory (removed unless ``--keep``), then the report
    ``name`` with the environment, ``targets`` and ``judge``'s verdicts, as a table and JSON."""
    load_at_start = os.getloadavg()[0]
    tmp = Path(tempfile.mkdtemp(prefix="ta40-bench-scale-"))
    try:
        result = work(tmp)
    finally:
        if not args.keep:
            shutil.rmtree(tmp, ignore_errors=True)
    report = {
        "benchmark": name,
        "environment": environment(cpus=str(os.cpu_count()),
                                   load_average_1min_at_start=f"{load_at_start:.2f}"),
        "seed": args.seed,
        "targets": targets,
        "result": result,
        "verdicts": judge(result),
        "temporary_directory": str(tmp) if args.keep else None,
    }
    emit(report, table(report), args.json_out)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=positive_int, default=200_000, help="poses (default 200000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cli", default=str(Path(sys.executable).parent / "ta40-calib"),
                        help="the ta40-calib executable (default: next to this Python)")
    parser.add_argument("--keep", action="store_true", help="keep the temporary directory")
    parser.add_argument("--json-out", type=Path, metavar="PATH", help="also write the JSON object to PATH")
    parser.add_argument("--sizes", type=positive_int, nargs="+", metavar="N",
                        help="run at each of these sizes and print the slopes against N (issue 22)")
    args = parser.parse_args(argv)
    if not Path(args.cli).exists():
        parser.error(f"{args.cli} not found: pass the ta40-calib executable with --cli")
    if args.sizes:
        return run_and_emit(args, "scale-slopes",
                            lambda tmp: scaling(args.cli, sorted(args.sizes), args.seed, tmp, args.keep),
                            scaling_verdicts, {**ISSUE22, "linear_slope": LINEAR_SLOPE}, format_scaling)
    return run_and_emit(args, "scale", lambda tmp: bench(args.cli, args.poses, args.seed, tmp),
                        verdicts, TARGETS, format_table)


if __name__ == "__main__":
    raise SystemExit(main())
