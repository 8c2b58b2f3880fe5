"""``ta40-calib history DB [--robot ID] [--diff [A B]] [--tolerance-mm T]``: the calibration
history and drift (:mod:`identification.history`)."""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING

from .args import MAX_TOLERANCE_MM, json_arg, tolerance_mm, whole_number

if TYPE_CHECKING:
    from ..history import Drift, Entry

__all__ = ["register", "run", "history_args"]

DEFAULT_TOLERANCE_MM = 0.1


def run(args: argparse.Namespace) -> int:
    from ta40_pin.errors import ParameterError

    from .. import history

    if args.diff is None:
        listed = history.entries(args.database, args.robot)
        if not listed and args.robot is not None:  # a mistyped robot, not an empty history
            robots = sorted({e.robot for e in history.entries(args.database)})
            raise ParameterError(f"{args.database} has no calibrations of robot {args.robot!r} "
                                 f"(robots there: {', '.join(robots) or 'none'})")
        print(json.dumps([e.__dict__ for e in listed], indent=1) if args.json else _listing(listed))
        return 0
    if len(args.diff) == 2:
        a, b = args.diff
    elif not args.diff and args.robot is not None:
        a, b = history.last_two(args.database, args.robot)
    else:
        raise ParameterError("--diff takes two ids (A B), or none with --robot ID (that robot's last two)")
    drift = history.diff(args.database, a, b, args.tolerance_mm)
    print(json.dumps(_drift_json(drift), indent=1) if args.json else _drift_text(drift))
    return 0


def _listing(listed: list[Entry]) -> str:
    if not listed:
        return "no calibrations"
    lines = [f"{'id':>4}  {'date':<25} {'robot':<12} {'instrument':<10} {'model':<13} {'poses':>6} "
             f"{'held-out mm':>11} {'residual mm':>11}"]
    for e in listed:
        heldout = "-" if e.heldout_rms_mm is None else f"{e.heldout_rms_mm:.4f}"
        lines.append(f"{e.id:>4}  {e.created:<25} {e.robot:<12} {e.instrument:<10} {e.model:<13} "
                     f"{e.poses:>6} {heldout:>11} {e.residual_rms_mm:>11.4f}")
    return "\n".join(lines)


def _drift_text(drift: Drift) -> str:
    lines = [f"calibration {drift.b.id} ({drift.b.created}) against {drift.a.id} ({drift.a.created}), "
             f"robot {drift.a.robot}",
             f"{'parameter':<18} {'A':>11} {'B':>11} {'change':>11} {'std':>9} {'z':>7}"]
    for p in drift.parameters:
        z = "taken up" if p.z != p.z else f"{p.z:7.2f}"  # NaN: the registrations took it up
        lines.append(f"{p.name:<18} {p.a:>11.5g} {p.b:>11.5g} {p.change:>11.3g} {p.std:>9.2g} {z:>7} "
                     f"{p.unit}")
    lines += [f"chi-square {drift.chi2:.3g} on {drift.dof} degrees of freedom: p = {drift.p_value:.3g}",
              f"tool-position change over the common calibrated workspace ({drift.poses} poses): "
              f"{drift.change_rms_mm:.4f} mm RMS, {drift.change_max_mm:.4f} mm max; uncertainty "
              f"{drift.uncertainty_mm:.4f} mm (1 sigma, RMS)",
              f"verdict against {drift.tolerance_mm:g} mm: {drift.verdict}"]
    return "\n".join(lines)


def _drift_json(drift: Drift) -> dict[str, object]:
    numbers = ("chi2", "dof", "p_value", "change_rms_mm", "change_max_mm", "uncertainty_mm", "tolerance_mm",
               "poses", "verdict")
    return {"a": drift.a.__dict__, "b": drift.b.__dict__, **{name: getattr(drift, name) for name in numbers},
            "parameters": [{**p.__dict__, "z": None if p.z != p.z else p.z} for p in drift.parameters]}


def history_args(p: argparse.ArgumentParser) -> None:
    """``--history DB --robot ID`` of ``calibrate``."""
    p.add_argument("--history", metavar="DB", help="append the calibration to this SQLite history (created "
                                                   "if missing; checked before any work); needs --robot")
    p.add_argument("--robot", metavar="ID", help="the arm's id in the history (a serial number, a cell name)")


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``history`` to the command line's subcommands."""
    p = sub.add_parser("history", help="list the calibrations of a history database, or judge the drift "
                                       "between two")
    p.add_argument("database", help="the SQLite file that calibrate --history writes (never modified here)")
    p.add_argument("--robot", metavar="ID", help="only this arm's calibrations")
    p.add_argument("--diff", nargs="*", type=whole_number(1), metavar="ID",
                   help="compare calibrations A B (ids the listing gives); with --robot and no ids, that "
                        "robot's last two")
    p.add_argument("--tolerance-mm", type=tolerance_mm, default=DEFAULT_TOLERANCE_MM, metavar="MM",
                   help="the RMS tool-position change accepted, mm (default "
                        f"{DEFAULT_TOLERANCE_MM:g}; at most {MAX_TOLERANCE_MM:g}): within tolerance, "
                        "drifted, or cannot tell")
    json_arg(p)
    p.set_defaults(run=run)
