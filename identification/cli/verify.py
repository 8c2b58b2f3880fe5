"""``ta40-calib verify``: Appendix A's closed forms against Pinocchio (:mod:`ta40_pin.verify`)."""

from __future__ import annotations

import argparse
import json

from .args import MAX_CONFIGURATIONS, seed_arg, whole_number

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``verify`` to the command line's subcommands."""
    p = sub.add_parser("verify", help="check Appendix A's closed forms against Pinocchio")
    p.add_argument("--configurations", type=whole_number(1, MAX_CONFIGURATIONS), default=1000, metavar="N",
                   help=f"random configurations to check the forms at (default 1000, at most "
                        f"{MAX_CONFIGURATIONS:,})")
    seed_arg(p)
    p.add_argument("--corrected", action="store_true", help="check the corrected forms")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from ta40_pin import appendix_a
    from ta40_pin.verify import verify

    result = verify(args.configurations, args.seed, corrected=args.corrected)
    # The corrected forms, checked in the same run at the same configurations.
    fixed = result if args.corrected else verify(args.configurations, args.seed, corrected=True,
                                                  check_fd=False)
    fixed_error = {e.label: e.max_abs_error for e in fixed.entries}
    if args.json:
        report = result.to_dict()
        report["corrected_forms"] = {
            "all_agree": not fixed.disagreeing,
            "max_abs_error": {label: fixed_error[label] for label in appendix_a.CORRECTED},
        }
        print(json.dumps(report, indent=1))
        return 0
    kind = "corrected" if result.corrected else "printed"
    print(
        f"Appendix A ({kind}) against Pinocchio at {result.n_configurations} random "
        f"configurations (seed {result.seed}), tolerance 1e-9 mm"
    )
    bad = result.disagreeing
    print(f"{len(result.entries) - len(bad)} of {len(result.entries)} entries agree.")
    if bad:
        print(f"\n{'entry':<11} {'max |error|':>13}  {'corrected form':>15}")
        for entry in bad:
            fix = f"{fixed_error[entry.label]:15.2g}" if entry.label in appendix_a.CORRECTED else (
                "  no correction")
            print(f"{entry.label:<11} {entry.max_abs_error:13.6g}  {fix}")
    print(f"Corrected closed forms: {len(fixed.entries) - len(fixed.disagreeing)} of "
          f"{len(fixed.entries)} entries agree.")
    if appendix_a.TRANSCRIPTION_REPAIRS:
        print(
            "\nRead with one closing parenthesis added at the end (unbalanced as printed): "
            + ", ".join(appendix_a.TRANSCRIPTION_REPAIRS)
        )
    print("\nColumns of the identification Jacobian (frame: errors in printed order):")
    for frame in range(7):
        cols = [m for m in result.column_map if m.frame == frame]
        desc = ", ".join(f"{m.col}={m.error}{'*' if m.tied else ''}" for m in cols)
        print(f"  frame {frame}: {desc}")
    print("  * the same sensitivity as another error; placed by the block order")
    print(
        "\nSensitivities vs finite differences of the exactly perturbed model: "
        f"max gap {result.sensitivity_fd_max_error:.2g} mm per unit error"
    )
    return 0
