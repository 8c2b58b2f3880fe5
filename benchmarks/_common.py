"""What every benchmark script shares: the environment record, argument types, output."""

from __future__ import annotations

import argparse
import json
import platform
from collections.abc import Callable
from pathlib import Path

import numpy as np


def environment(**extra: str) -> dict:
    """Versions and machine, recorded with every result."""
    import pinocchio as pin

    return {
        "python": platform.python_version(),
        "pinocchio": pin.__version__,
        "numpy": np.__version__,
        **extra,
        "machine": platform.machine(),
        "system": platform.system(),
    }


def positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def emit(report: dict, table: str, json_out: Path | None) -> None:
    """Print the table, then the JSON object; also write the JSON to ``json_out``."""
    text = json.dumps(report, indent=1)
    print(table)
    print(text)
    if json_out:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(text + "\n", encoding="utf-8")


def seeds_main(description: str, run: Callable[[int], dict], table: Callable[[dict], str],
               seeds: int) -> None:
    """The command line of a benchmark over random seeds: ``--seeds N --json-out PATH``."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--seeds", type=positive_int, default=seeds)
    parser.add_argument("--json-out", type=Path)
    args = parser.parse_args()
    report = run(args.seeds)
    emit(report, table(report), args.json_out)
