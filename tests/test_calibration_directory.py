"""A calibration directory is one thing: every command that reads one refuses a tampered file.

One harmonic calibration of a small simulated TA-40 is made once; each test copies it and
tampers with one file (a number of model.json edited, nominal.urdf replaced by another
robot's, joint3's origin in calibrated.urdf moved, report.json's tool frame edited,
model.json deleted, the covariance negated, a registration that is not a rotation, a
parameter of 1e308), then runs every consumer in-process. A refusal is one line naming the
file, exit 2, no traceback, nothing written; ``--accept-modified`` proceeds with a warning
naming the file, but never with numbers no command can use (:mod:`identification.integrity`).
"""

from __future__ import annotations

import json
import re
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from identification.cli import main
from identification.record import CalibrationRecord

UR5_URDF = Path(__file__).resolve().parent.parent / "data" / "ur5_gts3800" / "robot.urdf"


@pytest.fixture(scope="module")
def made(tmp_path_factory) -> Path:
    """sim/ (calibration.csv, heldout.csv, circles.csv, truth.json, poses.csv, targets.csv)
    and cal/, a harmonic calibration of it."""
    root = tmp_path_factory.mktemp("directory")
    assert main(["simulate", "--poses", "60", "--heldout", "10", "--harmonic-mrad", "1",
                 "--circle-points", "8", "--out", str(root / "sim")]) == 0
    assert main(["calibrate", str(root / "sim" / "calibration.csv"), "--model", "harmonic",
                 "--out", str(root / "cal")]) == 0
    text = (root / "sim" / "heldout.csv").read_text()
    lines = [line for line in text.splitlines() if not line.startswith("#")]
    header = lines[0].split(",")
    n_joints = sum(1 for name in header if re.fullmatch(r"q\d+", name))
    rows = [line.split(",") for line in lines[1:4]]
    (root / "sim" / "poses.csv").write_text("\n".join(",".join(r[:n_joints]) for r in [header, *rows]) + "\n")
    (root / "sim" / "targets.csv").write_text("\n".join(",".join(r[n_joints:n_joints + 3])
                                                        for r in [header, *rows]) + "\n")
    return root


@pytest.fixture
def cal(made, tmp_path) -> Path:
    """A fresh copy of the calibration, to tamper with."""
    return Path(shutil.copytree(made / "cal", tmp_path / "cal"))


def consumers(d: Path, sim: Path, out: Path) -> dict[str, list[str]]:
    """Every command that reads a calibration directory, on ``d``; outputs into ``out``."""
    return {
        "report": ["report", str(d)],
        "view": ["view", str(d), "--no-serve", "--out", str(out / "scene.html")],
        "validate": ["validate", str(d), str(sim / "heldout.csv")],
        "validate-urdf": ["validate", str(d / "calibrated.urdf"), str(sim / "heldout.csv")],
        "predict": ["predict", str(d), str(sim / "poses.csv"), "--out", str(out / "p.csv")],
        "accuracy": ["accuracy", "--calibration", str(d)],
        "compensate": ["compensate", str(d), str(sim / "targets.csv"), "--out", str(out / "c.csv")],
        "iso9283": ["iso9283", str(d), "--truth", str(sim / "truth.json"), "--cycles", "3"],
        "export-dh": ["export-dh", str(d), "--out", str(out / "dh.json")],
        "axes": ["axes", str(sim / "circles.csv"), str(d)],
        "export-ros": ["export-ros", str(d), "--out", str(out / "pkg")],
    }


COMMANDS = tuple(consumers(Path(), Path(), Path()))


def _edit_json(path: Path, change: Callable[[dict], None]) -> None:
    content = json.loads(path.read_text())
    change(content)
    path.write_text(json.dumps(content, indent=1) + "\n")


def _model_number(d: Path) -> None:
    def change(m: dict) -> None:
        m["parameters"][7]["value"] += 0.5  # frame1.trans_y, half a mm: plausible, and not the fit
    _edit_json(d / "model.json", change)


def _other_nominal(d: Path) -> None:
    shutil.copy(UR5_URDF, d / "nominal.urdf")


def _move_joint3(d: Path, by_m: float = 0.1) -> None:
    text = (d / "calibrated.urdf").read_text()
    at = text.index('<joint name="joint3"')
    origin = re.compile(r'<origin xyz="(\S+) ')
    found = origin.search(text, at)
    assert found is not None
    moved = repr(float(found.group(1)) + by_m)
    (d / "calibrated.urdf").write_text(text[:found.start(1)] + moved + text[found.end(1):])


def _tool_frame(d: Path) -> None:
    _edit_json(d / "report.json", lambda r: r["robot"].update(tool_frame="frame6"))


def _delete_model(d: Path) -> None:
    (d / "model.json").unlink()


def _negate_covariance(d: Path) -> None:
    _edit_json(d / "model.json", lambda m: m.update(covariance=(-np.array(m["covariance"], float)).tolist()))


def _not_a_rotation(d: Path) -> None:
    """A reflection: every entry within +-1 (the range check passes), det -1."""
    _edit_json(d / "report.json", lambda r: r["registration"].update(
        rotation=(np.diag([1.0, 1.0, -1.0]) @ np.array(r["registration"]["rotation"])).tolist()))


def _huge_parameter(d: Path) -> None:
    def change(m: dict) -> None:
        m["parameters"][7]["value"] = 1e308
    _edit_json(d / "model.json", change)


TAMPERED = {  # tamper -> the file a refusal names
    "model.json number": (_model_number, "model.json"),
    "nominal.urdf of another robot": (_other_nominal, "nominal.urdf"),
    "joint3 moved in calibrated.urdf": (_move_joint3, "calibrated.urdf"),
    "report.json's tool frame": (_tool_frame, "report.json"),
    "model.json deleted": (_delete_model, "model.json"),
    "covariance negated": (_negate_covariance, "model.json"),
    "registration not a rotation": (_not_a_rotation, "report.json"),
    "parameter of 1e308": (_huge_parameter, "model.json"),
}
UNUSABLE = {  # tampers whose numbers no command can use: refused even with --accept-modified (the key named)
    "covariance negated": "'covariance' is not positive semi-definite",
    "registration not a rotation": "'registration.rotation' is not a rotation",
    "parameter of 1e308": "'parameters' holds 1e+308",  # the input policy's range, before any other
}


def _snapshot(*directories: Path) -> dict[str, bytes]:
    return {str(p): p.read_bytes() for d in directories for p in sorted(d.rglob("*")) if p.is_file()}


def _refused(argv: list[str], capsys: pytest.CaptureFixture[str], warnings: int = 0) -> str:
    """Run a command that must refuse: exit 2, one error line on stderr after at most ``warnings``
    warning lines, no traceback; the error line."""
    status = main(argv)
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert status == 2, (status, captured.err)
    assert 1 <= len(lines) <= warnings + 1 and "Traceback" not in captured.err, captured.err
    assert all(": warning: " in line for line in lines[:-1]) and ": error: " in lines[-1], captured.err
    return lines[-1]


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize("tamper", TAMPERED)
def test_every_consumer_refuses_a_tampered_directory_naming_the_file(made, cal, tmp_path, tamper, command,
                                                                     capsys):
    """Each tampered file is one line naming it, exit 2, nothing written (before: most ran silently)."""
    spoil, name = TAMPERED[tamper]
    spoil(cal)
    out = tmp_path / "out"
    out.mkdir()
    before = _snapshot(cal, out)
    line = _refused(consumers(cal, made / "sim", out)[command], capsys)
    assert f"{cal / name}" in line, line
    assert "re-run calibrate" in line or "re-run ta40-calib calibrate" in line, line
    assert _snapshot(cal, out) == before


@pytest.mark.parametrize("command", COMMANDS)
def test_accept_modified_uses_an_edited_model_json_with_a_warning(made, cal, tmp_path, command, capsys):
    """--accept-modified: the command runs on the edited file and warns once, naming it."""
    _model_number(cal)
    out = tmp_path / "out"
    out.mkdir()
    status = main([*consumers(cal, made / "sim", out)[command], "--accept-modified"])
    err = capsys.readouterr().err
    assert status == 0, err
    warnings = [line for line in err.splitlines() if str(cal / "model.json") in line and "warning" in line]
    assert len(warnings) == 1 and "used anyway" in warnings[0], err


@pytest.mark.parametrize("tamper", UNUSABLE)
def test_numbers_no_command_can_use_are_refused_even_when_modified_files_are_accepted(made, cal, tmp_path,
                                                                                     tamper, capsys):
    spoil, name = TAMPERED[tamper]
    spoil(cal)
    for command in ("predict", "export-dh", "validate"):
        argv = [*consumers(cal, made / "sim", tmp_path)[command], "--accept-modified"]
        line = _refused(argv, capsys, warnings=1)  # the mismatch accepted, then the number refused
        assert f"{cal / name}: key {UNUSABLE[tamper]}" in line, line


def test_a_harmonic_calibration_without_model_json_is_refused_not_used_as_geometric(cal, made, tmp_path,
                                                                                    capsys):
    """An older record (no hashes) whose model.json is gone: refused, not the geometric fallback."""
    _edit_json(cal / "report.json", lambda r: (r.pop("files"), r.update(schema_version=5)))
    _delete_model(cal)
    line = _refused(consumers(cal, made / "sim", tmp_path)["predict"], capsys)
    assert f"{cal / 'model.json'} is missing, and the calibration's model is harmonic" in line, line
    assert main([*consumers(cal, made / "sim", tmp_path)["export-dh"], "--accept-modified"]) == 0
    err = capsys.readouterr().err
    assert "written before calibrations recorded their files' hashes" in err and "used anyway" in err


def test_an_older_record_without_hashes_is_read_with_one_warning(cal, made, tmp_path, capsys):
    _edit_json(cal / "report.json", lambda r: (r.pop("files"), r.update(schema_version=5)))
    assert main(consumers(cal, made / "sim", tmp_path)["export-dh"]) == 0
    warnings = [line for line in capsys.readouterr().err.splitlines() if "hashes" in line]
    assert len(warnings) == 1 and str(cal / "report.json") in warnings[0]


def test_report_json_records_the_hash_of_each_file_beside_it(cal):
    import hashlib

    files = json.loads((cal / "report.json").read_text())["files"]
    assert set(files) == {"calibrated.urdf", "nominal.urdf", "model.json", "poses.csv", "report.json"}
    for name in ("calibrated.urdf", "nominal.urdf", "model.json", "poses.csv"):
        assert files[name] == "sha256:" + hashlib.sha256((cal / name).read_bytes()).hexdigest()
    record = CalibrationRecord.read(cal)
    assert record.to_dict()["files"] == files  # a record's hashes are its values'


def test_validate_of_calibrated_urdf_evaluates_that_file_and_says_which_model_each_figure_is(
        cal, made, capsys):
    """With joint3's origin moved 1 mm (accepted), the URDF's figure moves; model.json's does not."""
    heldout = str(made / "sim" / "heldout.csv")
    assert main(["validate", str(cal / "calibrated.urdf"), heldout, "--json"]) == 0
    intact = json.loads(capsys.readouterr().out)
    _move_joint3(cal, 0.001)
    assert main(["validate", str(cal / "calibrated.urdf"), heldout, "--json", "--accept-modified"]) == 0
    moved = json.loads(capsys.readouterr().out)
    assert moved["evaluated"] == "urdf" and moved["after"] == moved["after_urdf"]
    assert moved["after"]["rms_mm"] > intact["after"]["rms_mm"] + 0.3
    assert moved["after_complete"] == pytest.approx(intact["after_complete"])
    assert main(["validate", str(cal), heldout]) == 2  # the directory: its files do not belong together
    capsys.readouterr()
    assert main(["validate", str(cal), heldout, "--accept-modified"]) == 0
    line = capsys.readouterr().out
    assert line.index("complete harmonic model (model.json)") < line.index("calibrated URDF alone")


def test_every_command_that_reads_a_calibration_takes_the_option_its_refusal_names(capsys):
    from identification.cli import READS_CALIBRATION
    from identification.integrity import ACCEPT_MODIFIED

    assert set(READS_CALIBRATION) == {c.removesuffix("-urdf") for c in COMMANDS}
    for command in READS_CALIBRATION:
        with pytest.raises(SystemExit):
            main([command, "--help"])
        assert ACCEPT_MODIFIED in capsys.readouterr().out, command
