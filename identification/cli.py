"""The ``ta40-calib`` command line.

It sits on top of both packages and is the only place that talks to people: one line
on a user error (exit status 2), never a traceback for bad input. Heavy modules are
imported inside each command so that start-up stays short.
"""

from __future__ import annotations

import argparse
import json
import sys

from ta40_pin.errors import CalibrationError

__all__ = ["main"]


def _cmd_verify(args: argparse.Namespace) -> int:
    from ta40_pin import appendix_a
    from ta40_pin.verify import verify

    result = verify(args.configurations, args.seed, corrected=args.corrected)
    if args.json:
        print(json.dumps(result.to_dict(), indent=1))
        return 0
    kind = "corrected" if result.corrected else "printed"
    print(
        f"Appendix A ({kind}) against Pinocchio at {result.n_configurations} random "
        f"configurations (seed {result.seed}), tolerance 1e-9 mm"
    )
    bad = result.disagreeing
    print(f"{len(result.entries) - len(bad)} of {len(result.entries)} entries agree.")
    if bad:
        print(f"\n{'entry':<11} {'max |error|':>13}  note")
        for entry in bad:
            fix = "corrected form agrees" if entry.label in appendix_a.CORRECTED else ""
            print(f"{entry.label:<11} {entry.max_abs_error:13.6g}  {fix}")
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


def _cmd_make_urdf(args: argparse.Namespace) -> int:
    from ta40_pin.dh import TA40_DH
    from ta40_pin.urdf_gen import TA40_URDF_PATH, dh_to_urdf, write_text_atomic

    out = args.out or TA40_URDF_PATH
    write_text_atomic(out, dh_to_urdf(TA40_DH))
    print(f"wrote {out}")
    return 0


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ta40-calib",
        description="Kinematic calibration of serial arms (TA-40 first) on Pinocchio.",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("verify", help="check Appendix A's closed forms against Pinocchio")
    p.add_argument("--configurations", type=int, default=1000, metavar="N")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--corrected", action="store_true", help="check the corrected forms")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=_cmd_verify)

    p = sub.add_parser("make-urdf", help="regenerate urdf/ta40.urdf from the DH table")
    p.add_argument("--out", help="where to write (default: the bundled urdf/ta40.urdf)")
    p.set_defaults(run=_cmd_make_urdf)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except CalibrationError as err:
        print(f"ta40-calib {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"ta40-calib {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
