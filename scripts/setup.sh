#!/usr/bin/env bash
# Create .venv and install ta40-calib (editable) with its test tools. Safe to re-run.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
# setuptools' editable install (a meta path finder that maps identification/ and ta40_pin/ to
# this checkout, nothing else) ends with an "Editable installation" notice that pip shows as a
# BuildBackendWarning box even with -q. It is information, not a problem: the folders it warns
# about are these very packages. A .pth of the whole checkout would avoid it, and would make
# tests/ and benchmarks/ importable from anywhere; so filter that one message instead.
PYTHONWARNINGS="ignore:Editable installation" .venv/bin/python -m pip install -q -e ".[test,docs]"
