"""The names issue 20 changed keep working for a release, each with a DeprecationWarning:
measurements -> instruments, models -> terms, error_model -> kinematic_errors, model ->
calibrated_model (so that "model" means one thing)."""

from __future__ import annotations

import subprocess
import sys

import pytest

RENAMED = [("identification.measurements.camera", "identification.instruments.camera", "CameraMeasurement"),
           ("identification.models.selection", "identification.terms.selection", "select_model"),
           ("identification.error_model", "identification.kinematic_errors", "ErrorModel"),
           ("identification.model", "identification.calibrated_model", "CalibratedModel")]


@pytest.mark.parametrize("old, new, name", RENAMED, ids=[r[0] for r in RENAMED])
def test_an_old_name_warns_once_and_is_the_new_module(old, new, name):
    code = (f"import warnings, importlib\n"
            f"with warnings.catch_warnings(record=True) as caught:\n"
            f"    warnings.simplefilter('always')\n"
            f"    old = importlib.import_module({old!r})\n"
            f"new = importlib.import_module({new!r})\n"
            f"assert old is new and getattr(old, {name!r}) is getattr(new, {name!r})\n"
            f"messages = [str(w.message) for w in caught if w.category is DeprecationWarning]\n"
            f"assert any({new.split('.')[1]!r} in m for m in messages), messages\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


def test_the_package_itself_uses_no_old_name():
    """Every module imported with DeprecationWarning as an error: none reaches an old name."""
    code = ("import importlib, pathlib, warnings\n"
            "import identification\n"
            "warnings.simplefilter('error', DeprecationWarning)\n"
            "root = pathlib.Path(identification.__file__).parent\n"
            "for path in sorted(root.rglob('*.py')):\n"
            "    parts = path.relative_to(root.parent).with_suffix('').parts\n"
            "    old = parts[1] in ('measurements', 'models', 'error_model', 'model')\n"
            "    if old or parts[-1] == '__main__':\n"
            "        continue\n"
            "    importlib.import_module('.'.join(parts[:-1] if parts[-1] == '__init__' else parts))\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
