"""Every command that reads a calibration works with every model and every instrument, or
refuses in one line that says why.

The matrix: the models (geometric, compliance, harmonic1, harmonic, full, generalized) x
the instruments (a tool point, a pose, reflectors, a camera, planes) x the commands that
read a calibration directory (report, view, validate, predict, accuracy, compensate,
iso9283, export-dh). Each calibration is built once, from a small simulated data set, and
each command is run in-process through ``identification.cli.main``. A cell that works is
checked against the simulated truth where the truth says something (the held-out error
after calibration is below the nominal arm's; a compensated command puts the *true* arm on
its target); a cell that refuses exits 2 with one line and no traceback, writes nothing,
and says why.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np
import pytest

from identification.calibrated_model import CalibratedModel
from identification.cli import main
from identification.data import write_measurements
from identification.instruments import read_camera_info
from identification.iso9283 import read_truth
from identification.kinematic_errors import ErrorModel
from identification.record import CalibrationRecord
from identification.simulation import simulate, simulate_camera, simulate_planes, simulate_reflectors
from identification.workflow import load_robot

from .test_instruments import CAMERA_INFO, TARGETS_MM
from .test_instruments import OFFSETS_MM as REFLECTORS_MM

MODELS = ("geometric", "compliance", "harmonic1", "harmonic", "full", "coupled", "generalized")
GP_MODELS = ("harmonic+gp",)
"""With the residual GP: tool points only (calibrate refuses it for other readings)."""
INSTRUMENTS = ("point", "pose", "reflectors", "camera", "planes")
COMMANDS = ("view", "report", "validate", "predict", "accuracy", "compensate", "iso9283", "export-dh")
N_POSES = 40

TOOL_POINT_UNKNOWN = "not the tool point, whose errors are in their offsets"
"""Reflectors and camera targets: their offsets take up the tool frame's errors."""
REFUSED = {
    ("reflectors", "compensate"): TOOL_POINT_UNKNOWN,
    ("camera", "compensate"): TOOL_POINT_UNKNOWN,
    ("reflectors", "iso9283"): TOOL_POINT_UNKNOWN,
    ("camera", "iso9283"): TOOL_POINT_UNKNOWN,
    ("reflectors", "accuracy"): "is computed for a point (equal weights) or a pose measurement",
    ("planes", "accuracy"): "is computed for a point (equal weights) or a pose measurement",
    ("planes", "iso9283"): "a planes calibration places the arm in its planes' frame",
}
"""(instrument, command) -> what the one-line refusal says, for every model."""


def _truth(robot, true_x, instrument) -> dict:
    """truth.json of a simulated instrument experiment, as ``simulate`` writes one."""
    return {"robot": {"urdf": robot.source, "tool_frame": robot.tool_frame},
            "true_errors": {n: float(v) for n, v in zip(ErrorModel(robot).names, true_x)},
            "instrument_rotation": instrument.rotation.tolist(),
            "instrument_translation_mm": instrument.translation_mm.tolist()}


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("consumers")


@functools.cache
def _experiment(root: Path, instrument: str) -> dict:
    """cal.csv, held.csv, truth.json of one instrument; calibrate's extra options; the held-out
    true tool positions (instrument frame, mm) where the experiment has them."""
    robot = load_robot()
    em = ErrorModel(robot)
    directory = root / instrument
    directory.mkdir()
    options: list[str] = []
    true_tool = None
    if instrument in ("point", "pose"):  # the point twin sags: the joint terms have something to find
        ex = simulate(em, N_POSES, 10, noise_mm=0.05, seed=1, measurement=instrument,
                      deflection_mm=0.5 if instrument == "point" else 0.0)
        calibration, heldout, truth = ex.calibration, ex.heldout, ex.truth(robot)
        true_tool = ex.heldout_true_mm
    elif instrument == "planes":
        ex_planes = simulate_planes(em, 3, 40, 10, noise_mm=0.01, seed=3)
        held = np.arange(len(ex_planes.calibration)) % 5 == 0
        calibration, heldout = ex_planes.calibration.subset(~held), ex_planes.calibration.subset(held)
        truth, true_tool = _truth(robot, ex_planes.true_x, ex_planes.instrument), None
    else:
        if instrument == "reflectors":
            ex_inst = simulate_reflectors(em, REFLECTORS_MM, N_POSES, 10, noise=0.05, seed=1)
        else:
            (directory / "camera.yaml").write_text(CAMERA_INFO)
            options = ["--camera", str(directory / "camera.yaml")]
            intrinsics = read_camera_info(directory / "camera.yaml")
            ex_inst = simulate_camera(em, TARGETS_MM, intrinsics, N_POSES, 10, pixel_noise_px=0.5, seed=3)
        calibration, heldout = ex_inst.calibration, ex_inst.heldout
        truth = _truth(robot, ex_inst.true_x, ex_inst.instrument)
    write_measurements(directory / "cal.csv", calibration)
    write_measurements(directory / "held.csv", heldout)
    (directory / "truth.json").write_text(json.dumps(truth))
    q = heldout.q_rad[:3]
    (directory / "poses.csv").write_text("q1,q2,q3,q4,q5,q6\n" + "".join(
        ",".join(repr(float(v)) for v in row) + "\n" for row in q))
    return {"dir": directory, "options": options, "q": q,
            "true_tool": None if true_tool is None else true_tool[:3]}


@functools.cache
def _calibration(root: Path, model: str, instrument: str) -> Path:
    ex = _experiment(root, instrument)
    out = ex["dir"] / model
    code = main(["calibrate", str(ex["dir"] / "cal.csv"), "--out", str(out), "--model", model,
                 *ex["options"]])
    assert code == 0, (model, instrument)
    return out


def _run(capsys, *argv) -> tuple[int, str, str]:
    capsys.readouterr()
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _files(directory: Path) -> set[str]:
    return {str(p.relative_to(directory)) for p in directory.rglob("*")}


KNOWN = {
    **{("generalized", "camera", command): pytest.mark.skip(
        reason="the fit takes minutes of Levenberg-Marquardt iterations: 200+ wrench terms that pixels "
        "barely see") for command in COMMANDS},
}
"""Cells that do not work yet, with why (a fixed one fails its xfail: take it out)."""
CELLS = [pytest.param(m, i, c, marks=KNOWN.get((m, i, c), ()), id=f"{m}-{i}-{c}")
         for m in MODELS for i in INSTRUMENTS for c in COMMANDS]
CELLS += [pytest.param(m, "point", c, id=f"{m}-point-{c}") for m in GP_MODELS for c in COMMANDS]


@pytest.mark.parametrize(("model", "instrument", "command"), CELLS)
def test_every_command_reads_every_calibration_or_refuses_in_one_line(root, capsys, model, instrument,
                                                                      command):
    cal = _calibration(root, model, instrument)
    ex = _experiment(root, instrument)
    out = cal.parent / f"{cal.name}-{command}.out"  # an output inside the calibration is refused
    argv = _argv(command, cal, ex, out)
    before = _files(cal)
    code, stdout, stderr = _run(capsys, *argv)
    reason = REFUSED.get((instrument, command))
    if reason is not None:
        assert code == 2 and len(stderr.strip().splitlines()) == 1 and "Traceback" not in stderr, stderr
        assert reason in stderr, stderr
        assert _files(cal) == before  # nothing written
        return
    assert code == 0, stderr
    CHECKS[command](cal, ex, out, stdout, stderr, model, instrument)


def _argv(command: str, cal: Path, ex: dict, out: Path) -> list:
    return {
        "view": ["view", cal, "--no-serve"],  # DIR/scene.html, which the report then embeds
        "report": ["report", cal],
        "validate": ["validate", cal, ex["dir"] / "held.csv", "--json", *ex["options"]],
        "predict": ["predict", cal, ex["dir"] / "poses.csv", "--out", out],
        "accuracy": ["accuracy", "--calibration", cal, "--json", *ex["options"]],  # a camera's: px
        "compensate": ["compensate", cal, _targets(cal, ex), "--out", out],
        "iso9283": ["iso9283", cal, "--truth", ex["dir"] / "truth.json", "--cycles", 3],
        "export-dh": ["export-dh", cal, "--out", out, "--configurations", 20],
    }[command]


def _targets(cal: Path, ex: dict) -> Path:
    """One target: where the true arm puts the tool at joints inside the range (45% of each),
    instrument frame, mm; for planes, whose frame the truth does not share, the calibrated arm."""
    path = cal.parent / "targets.csv"
    if not path.exists():
        record = CalibrationRecord.read(cal)
        em = ErrorModel(record.nominal_robot())
        q = (em.lower_rad + 0.45 * (em.upper_rad - em.lower_rad))[None]
        planes = record.measurement.kind == "planes"
        tool = CalibratedModel.load(cal).positions_mm(q) if planes else _true_tool(ex, record, q)
        path.write_text("x,y,z\n" + ",".join(repr(float(v)) for v in tool[0]) + "\n")
    return path


def _true_tool(ex: dict, record: CalibrationRecord, q_rad: np.ndarray) -> np.ndarray:
    """The simulated true arm's tool at commanded ``q_rad``, instrument frame, mm."""
    truth = read_truth(str(ex["dir"] / "truth.json"), record)
    return truth.positions_mm(ErrorModel(record.nominal_robot()), q_rad)


def _check_report(cal, ex, out, stdout, stderr, model, instrument) -> None:
    page = (cal / "report" / "report.html").read_text()
    iso = page.split('<section id="iso9283">')[1].split("</section>")[0]
    if instrument in ("reflectors", "camera"):
        assert TOOL_POINT_UNKNOWN in iso, iso
    else:
        assert '<table id="iso9283">' in iso, iso
    assert "must have shape" not in page


def _check_view(cal, ex, out, stdout, stderr, model, instrument) -> None:
    assert (cal / "scene.html").stat().st_size > 10_000


def _check_validate(cal, ex, out, stdout, stderr, model, instrument) -> None:
    check = json.loads(stdout)
    unit = check["unit"]
    assert check["model"] == model
    assert check["after"][f"rms_{unit}"] < 0.5 * check["before"][f"rms_{unit}"], check


def _check_predict(cal, ex, out, stdout, stderr, model, instrument) -> None:
    rows = [line.split(",") for line in out.read_text().splitlines() if not line.startswith("#")]
    values = np.array(rows[1:], float)
    assert values.shape[0] == len(ex["q"]) and np.isfinite(values).all()
    if ex["true_tool"] is not None:  # near the true arm's tool (the nominal arm is about 7 mm off)
        header = rows[0]
        predicted = values[:, [header.index(c) for c in "xyz"]]
        # the point twin sags 0.5 mm RMS, which only the models with gravity terms hold
        bound_mm = 0.5 if model in ("compliance", "full", "generalized") or instrument == "pose" else 1.5
        miss_mm = np.linalg.norm(predicted - ex["true_tool"], axis=1)
        assert miss_mm.max() < bound_mm, (miss_mm, model)


def _check_accuracy(cal, ex, out, stdout, stderr, model, instrument) -> None:
    stated = json.loads(stdout)
    unit = "px" if instrument == "camera" else "mm"
    assert stated["unit"] == unit
    assert 0.0 < stated[f"model_error_rms_{unit}"] < stated[f"heldout_measured_rms_{unit}"] < np.inf


@pytest.mark.parametrize("argv", [
    ["accuracy", "--calibration", "{cal}"],
    ["predict", "{cal}", "{poses}", "--out", "{out}", "--interval", "0.95"],
], ids=["accuracy", "predict-interval"])
def test_a_camera_calibrations_px_accuracy_without_intrinsics_is_refused_naming_camera(root, capsys, argv):
    cal = _calibration(root, "geometric", "camera")
    ex = _experiment(root, "camera")
    before = _files(cal)
    names = {"cal": cal, "poses": ex["dir"] / "poses.csv", "out": cal.parent / f"{cal.name}-refused.csv"}
    code, _, stderr = _run(capsys, *[a.format(**names) for a in argv])
    assert code == 2 and len(stderr.strip().splitlines()) == 1 and "Traceback" not in stderr, stderr
    assert "pass --camera camera_info.yaml" in stderr and str(cal) in stderr, stderr
    assert _files(cal) == before


@pytest.mark.parametrize("command", ["accuracy", "predict"])
def test_camera_intrinsics_for_a_calibration_that_is_not_a_cameras_are_refused_by_name(root, capsys, command):
    cal = _calibration(root, "geometric", "point")
    camera = _experiment(root, "camera")["dir"] / "camera.yaml"
    ex = _experiment(root, "point")
    argv = (["accuracy", "--calibration", cal] if command == "accuracy"
            else ["predict", cal, ex["dir"] / "poses.csv", "--out", cal.parent / f"{cal.name}-refused.csv"])
    before = _files(cal)
    code, _, stderr = _run(capsys, *argv, "--camera", camera)
    assert code == 2 and len(stderr.strip().splitlines()) == 1, stderr
    assert f"--camera {camera}" in stderr and "not a camera calibration" in stderr, stderr
    assert _files(cal) == before


def _check_compensate(cal, ex, out, stdout, stderr, model, instrument) -> None:
    rows = [line for line in out.read_text().splitlines() if not line.startswith("#")]
    values = np.array(rows[1].split(","), float)
    assert values[-1] == 1, rows  # reachable
    if instrument == "planes":  # its frame is the planes', which the base's errors move: no truth to compare
        return
    record = CalibrationRecord.read(cal)
    target = np.loadtxt(cal.parent / "targets.csv", delimiter=",", skiprows=1)
    reached = _true_tool(ex, record, values[None, :-2])[0]
    assert np.linalg.norm(reached - target) < 0.5, (reached, target)


def _check_iso9283(cal, ex, out, stdout, stderr, model, instrument) -> None:
    table = [line.split() for line in stdout.splitlines() if line.startswith("P")]
    ap_before, ap_after = (np.array([float(row[k]) for row in table]) for k in (1, 2))
    assert len(table) == 5 and ap_after.max() < 0.5 and ap_after.max() < ap_before.min(), stdout


def _check_export_dh(cal, ex, out, stdout, stderr, model, instrument) -> None:
    assert json.loads(out.read_text())["joints"]
    if model == "geometric":
        assert "every error of the calibration is in the table" in stdout
    else:
        assert f"the table holds the geometric part of the {model} model only" in stdout
        assert "calibrated.urdf alone (geometric errors only) is RMS" in stdout + stderr


CHECKS = {"report": _check_report, "view": _check_view, "validate": _check_validate,
          "predict": _check_predict, "accuracy": _check_accuracy, "compensate": _check_compensate,
          "iso9283": _check_iso9283, "export-dh": _check_export_dh}


@pytest.fixture(scope="module")
def sagging(tmp_path_factory) -> Path:
    """A TA-40 sagging 1.5 mm RMS under gravity (simulate --deflection-mm), 80 poses."""
    root = tmp_path_factory.mktemp("sagging")
    assert main(["simulate", "--poses", "80", "--heldout", "20", "--deflection-mm", "1.5", "--out",
                 str(root / "sim")]) == 0
    return root


def test_iso9283_of_a_sagging_arm_compensates_with_the_complete_model(sagging, capsys):
    """The truth's cycles sag (truth.json holds the compliance): commands from the full model
    reach the targets at the noise level, commands from a geometric fit miss them by the sag
    the geometry cannot hold."""
    ap_after = {}
    for model in ("geometric", "full"):
        assert main(["calibrate", str(sagging / "sim" / "calibration.csv"), "--model", model, "--out",
                     str(sagging / model)]) == 0
        code, out, err = _run(capsys, "iso9283", sagging / model, "--truth", sagging / "sim" / "truth.json",
                              "--cycles", 5)
        assert code == 0, err
        ap_after[model] = max(float(line.split()[2]) for line in out.splitlines() if line.startswith("P"))
    assert ap_after["full"] < 0.1 < 0.2 < ap_after["geometric"], ap_after


def test_calibrate_and_export_dh_say_how_far_the_urdf_is_from_the_complete_model(sagging, capsys):
    """The gap, recomputed here from Pinocchio on calibrated.urdf and predict's output at the
    rows of poses.csv, is the one printed; beyond the noise it is a warning naming predict."""
    import pinocchio as pin

    from ta40_pin.robot import Robot

    cal = sagging / "full-gap"
    code, out, err = _run(capsys, "calibrate", sagging / "sim" / "calibration.csv", "--model", "full",
                          "--out", cal, "--json")
    assert code == 0
    gap = json.loads(out)["urdf_gap"]
    assert "warning: calibrated.urdf alone (geometric errors only) is RMS" in err and "predict" in err
    record = CalibrationRecord.read(cal)
    q = record.poses.q_rad[~record.poses.outlier]
    (sagging / "fit_poses.csv").write_text("q1,q2,q3,q4,q5,q6\n" + "".join(
        ",".join(repr(float(v)) for v in row) + "\n" for row in q))
    assert main(["predict", str(cal), str(sagging / "fit_poses.csv"), "--out", str(sagging / "p.csv")]) == 0
    lines = [line for line in (sagging / "p.csv").read_text().splitlines() if not line.startswith("#")]
    complete = np.array([row.split(",") for row in lines[1:]], float)[:, 6:9]
    robot = Robot.from_urdf(str(cal / "calibrated.urdf"), "tool")
    data = robot.model.createData()
    urdf = []
    for qi in q:
        pin.framesForwardKinematics(robot.model, data, qi)
        urdf.append(data.oMf[robot.model.getFrameId("tool")].translation * 1e3)
    distance = np.linalg.norm(np.array(urdf) - complete, axis=1)
    assert gap["rms_mm"] == pytest.approx(np.sqrt(np.mean(distance**2)), rel=1e-6)
    assert gap["max_mm"] == pytest.approx(distance.max(), rel=1e-6)
    assert gap["beyond_noise"] and gap["rms_mm"] > 0.3  # a sag of 1.5 mm RMS is not geometry
    code, out, err = _run(capsys, "export-dh", cal, "--out", sagging / "dh.json")
    assert code == 0 and "every error of the calibration is in the table" not in out
    assert "the table holds the geometric part of the full model only" in out
    assert f"is RMS {gap['rms_mm']:.4f} mm" in err and "ta40-calib predict" in err


def test_a_complete_model_of_a_rigid_arm_is_not_warned_about(tmp_path, capsys):
    """A geometric twin calibrated with the full model: its URDF is within the noise of it."""
    assert main(["simulate", "--poses", "80", "--heldout", "5", "--out", str(tmp_path / "sim")]) == 0
    code, out, err = _run(capsys, "calibrate", tmp_path / "sim" / "calibration.csv", "--model", "full",
                          "--out", tmp_path / "cal", "--json")
    gap = json.loads(out)["urdf_gap"]
    assert code == 0 and not gap["beyond_noise"] and gap["rms_mm"] < gap["noise_mm"], gap
    assert "calibrated.urdf alone" not in err


def test_iso9283_refuses_the_truth_of_another_robot(sagging, tmp_path, capsys):
    """A TA-40 truth on a UR5 calibration (other joints), and on a TA-40 whose nominal arm is
    1 mm longer (same joints): one line each, exit 2, as validate refuses another robot's data."""
    ur5 = Path(__file__).resolve().parents[1] / "data" / "ur5_gts3800"
    assert main(["calibrate", str(ur5 / "calib.csv"), "--urdf", str(ur5 / "robot.urdf"),
                 "--model", "geometric", "--out", str(tmp_path / "ur5")]) == 0
    truth = sagging / "sim" / "truth.json"
    code, out, err = _run(capsys, "iso9283", tmp_path / "ur5", "--truth", truth)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err and not out
    assert "another robot" in err and "shoulder_pan" in err and "joint1" in err, err

    robot = load_robot()
    longer = tmp_path / "longer.urdf"
    text = Path(robot.source).read_text()
    origin = '<origin xyz="0.753 0.0 0.0"'  # frame2_joint: the TA-40's 753 mm link
    assert text.count(origin) == 1
    longer.write_text(text.replace(origin, '<origin xyz="0.754 0.0 0.0"'))
    assert main(["calibrate", str(sagging / "sim" / "calibration.csv"), "--urdf", str(longer),
                 "--model", "geometric", "--out", str(tmp_path / "longer")]) == 0
    code, out, err = _run(capsys, "iso9283", tmp_path / "longer", "--truth", truth)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert "another robot" in err and "mm from the calibration's nominal.urdf" in err, err
