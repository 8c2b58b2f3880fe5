"""The calibration record: one value from a calibration, its JSON, and the one reader that
report, view and validate share; reports, scenes and validations drawn from memory."""

from __future__ import annotations

import dataclasses
import html
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from identification.cli import main
from identification.data import MeasurementSet, read_measurements, write_measurements
from identification.kinematic_errors import ErrorModel
from identification.record import (
    READ_VERSIONS,
    SCHEMA,
    SCHEMA_VERSION,
    CalibrationRecord,
    RecordFileError,
    read_robot_record,
)
from identification.report import FIGURES, write_report
from identification.simulation import simulate
from identification.terms import MODELS
from identification.validation import validate
from identification.workflow import calibrate_measurements, load_robot
from ta40_pin.robot import Robot

from .conftest import UR5_DATA
from .test_report import _body, _parse

OUTLIER_ROWS = (4, 19)


@pytest.fixture(scope="module")
def ta40():
    """A simulated TA-40 with two gross outliers and a joint that never moves: every list
    of the record (outliers, undetermined, warnings) holds something."""
    robot = load_robot()
    em = ErrorModel(robot)
    experiment = simulate(em, n_poses=60, n_heldout=30, noise_mm=0.05, seed=6)
    q = experiment.calibration.q_rad.copy()
    q[:, 5] = 0.3
    measured = experiment.instrument.apply(em.positions_mm(experiment.true_x, q))
    measured += np.random.default_rng(2).normal(0.0, 0.05, measured.shape)
    measured[[r - 1 for r in OUTLIER_ROWS]] += [[6.0, 0.0, 0.0], [0.0, 0.0, -5.0]]
    data = MeasurementSet(q, measured, "sim.csv", tuple(range(2, 62)))
    calibration = calibrate_measurements(robot, data, model="geometric")
    assert [o.row for o in calibration.outliers] == list(OUTLIER_ROWS) and calibration.undetermined
    return robot, calibration, experiment


@pytest.fixture(scope="module")
def ur5():
    robot = load_robot(UR5_DATA / "robot.urdf")
    calibration = calibrate_measurements(robot, read_measurements(UR5_DATA / "calib.csv", 6),
                                         model="geometric")
    return robot, calibration, read_measurements(UR5_DATA / "valid.csv", 6)


@pytest.fixture(scope="module")
def ur5_auto():
    """The UR5 calibrated as the command line does: the model chosen by cross-validation."""
    robot = load_robot(UR5_DATA / "robot.urdf")
    calibration = calibrate_measurements(robot, read_measurements(UR5_DATA / "calib.csv", 6), model="auto")
    return robot, calibration, read_measurements(UR5_DATA / "valid.csv", 6)


@pytest.fixture(scope="module")
def written(tmp_path_factory, ur5):
    """The UR5 calibration as calibrate writes it."""
    out = tmp_path_factory.mktemp("record") / "cal"
    robot, calibration, _ = ur5
    CalibrationRecord.from_calibration(robot, calibration).write(out)
    return out


# --------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("case", ["ta40", "ur5", "ur5_auto"])
def test_a_record_survives_its_json_and_its_directory_unchanged(request, tmp_path, case):
    robot, calibration, _ = request.getfixturevalue(case)
    record = CalibrationRecord.from_calibration(robot, calibration)
    text = record.to_json()
    again = CalibrationRecord.from_json(text, poses=record.poses, calibrated_urdf=record.calibrated_urdf,
                                        nominal_urdf=record.nominal_urdf, model_json=record.model_json)
    assert again == record
    for f in dataclasses.fields(record):  # field by field, so that a failure names the field
        if f.compare:
            assert getattr(again, f.name) == getattr(record, f.name), f.name
    assert again.to_json() == text  # every number reads back to the float that was written
    assert record.write(tmp_path / "cal") == tmp_path / "cal"
    read = CalibrationRecord.read(tmp_path / "cal")
    assert read == record and read.source == str(tmp_path / "cal" / "report.json")
    assert (tmp_path / "cal" / "report.json").read_text() == text
    content = json.loads(text)
    assert (content["schema"], content["schema_version"]) == (SCHEMA, SCHEMA_VERSION)
    assert content["measurement"] == {"kind": "point", "noise": {}, "reference": {}}
    assert list(content)[:4] == ["schema", "schema_version", "files", "robot"]
    assert read.model_json == record.model_json != ""
    if case == "ur5_auto":
        selection = content["model"]["selection"]
        chosen = calibration.selection.chosen  # the physical candidates, then the GP on the best of them
        assert [c["name"] for c in selection["candidates"]] == [*MODELS, chosen.removesuffix("+gp") + "+gp"]
        assert content["model"]["name"] == calibration.selection.chosen != "geometric"
        assert content["model"]["requested"] == "auto"
        assert selection["unit"] == "mm" and read.model.unit == "mm"
        # version 4 held the same numbers as cv_rms_mm, cv_se_mm, fold_rms_mm, in mm, with no unit
        old = json.loads(text)
        old["schema_version"] = 4
        old_selection = old["model"]["selection"]
        del old_selection["unit"]
        for c in old_selection["candidates"]:
            for key in ("cv_rms", "cv_se", "fold_rms"):
                c[key + "_mm"] = c.pop(key)
        (tmp_path / "cal" / "report.json").write_text(json.dumps(old))
        assert CalibrationRecord.read(tmp_path / "cal").model == read.model


def test_a_pose_calibration_records_its_measurement_and_noise(tmp_path):
    robot = load_robot()
    experiment = simulate(ErrorModel(robot), 40, 1, noise_mm=0.05, seed=2, measurement="pose")
    calibration = calibrate_measurements(robot, experiment.calibration, model="geometric")
    record = CalibrationRecord.from_calibration(robot, calibration)
    model = calibration.result.measurement
    assert record.measurement.kind == "pose"
    assert record.measurement.noise == {"position_noise_mm": model.position_noise_mm,
                                        "rotation_noise_rad": model.rotation_noise_rad}
    assert record.write(tmp_path / "cal") and CalibrationRecord.read(tmp_path / "cal") == record
    assert json.loads(record.to_json())["measurement"]["noise"]["position_noise_mm"] == 0.05


def test_the_record_holds_what_the_calibration_found(ta40):
    robot, calibration, _ = ta40
    record = CalibrationRecord.from_calibration(robot, calibration)
    result = calibration.result
    assert record.outliers == calibration.outliers and record.fixed == calibration.fixed
    assert record.undetermined == calibration.undetermined and record.warnings == calibration.warnings
    assert record.identifiable == result.identifiable.names
    assert {e.name: (e.value, e.std) for e in record.estimates} == result.estimates
    assert record.residuals.rms_mm == result.rms_residual_mm and record.n_poses == 58
    assert record.robot.joints == tuple(ErrorModel(robot).joint_names)
    assert record.data.n_rows == 60 and list(record.poses.line[:2]) == [2, 3]
    assert sorted(np.flatnonzero(record.poses.outlier) + 1) == list(OUTLIER_ROWS)
    assert record.outlier_rejection.factor == pytest.approx(
        record.outlier_rejection.threshold_mm / record.outlier_rejection.sigma_hat_mm)
    np.testing.assert_array_equal(record.registration.homogeneous_m()[:3, :3], result.registration.rotation)


@pytest.mark.parametrize("measurement", ["point", "pose"])
def test_a_calibration_computes_the_nominal_tool_points_of_its_rows_once(monkeypatch, measurement):
    """The data checks compute the nominal arm's tool point of every row; the determinability
    test's registration and the record's nominal column are given them (not computed again),
    and hold the numbers they compute on their own."""
    import traceback

    robot = load_robot()
    experiment = simulate(ErrorModel(robot), n_poses=60, n_heldout=5, seed=7, measurement=measurement)
    data = experiment.calibration
    computed = []
    placements = ErrorModel._placements

    def counted(self, x, q):
        if not np.any(x) and len(q) == len(data):
            computed.append({name for frame in traceback.extract_stack()
                             for name in (Path(frame.filename).name, frame.name)})
        return placements(self, x, q)

    monkeypatch.setattr(ErrorModel, "_placements", counted)
    calibration = calibrate_measurements(robot, data, model="geometric")
    record = CalibrationRecord.from_calibration(robot, calibration)
    assert sum("checks.py" in names for names in computed) == 1 and calibration.nominal_mm is not None
    assert not any({"_noise_level", "register"} <= names or "build.py" in names for names in computed)
    result = calibration.result
    own = result.measurement.record_positions(result, data)
    np.testing.assert_array_equal(record.poses.nominal_registered_mm, np.round(own.nominal, 9))
    np.testing.assert_array_equal(result.measurement.register(result.error_model, data).rotation,
                                  result.measurement.register(result.error_model, data,
                                                              calibration.nominal_mm).rotation)


def test_a_record_answers_each_question_once_and_keeps_the_answer_with_itself(written):
    """The report asks a record the same questions more than once (its accuracy prediction,
    complete model, ISO 9283 poses): each is computed once per record, an equal record read
    again computes its own, and a question whose computation failed is computed again."""
    from identification.accuracy import record_covariance

    first, again = CalibrationRecord.read(written), CalibrationRecord.read(written)
    assert first == again
    calls: list[str] = []

    def compute(name):
        calls.append(name)
        return object()

    answer = first.answer("q", lambda: compute("first"))
    assert first.answer("q", lambda: compute("first")) is answer and calls == ["first"]
    assert again.answer("q", lambda: compute("again")) is not answer and calls == ["first", "again"]

    def failing():
        calls.append("failed")
        raise RuntimeError("no answer")

    for _ in range(2):
        with pytest.raises(RuntimeError):
            first.answer("r", failing)
    assert calls[-2:] == ["failed", "failed"]
    kept = record_covariance(first)
    assert record_covariance(first) is kept and record_covariance(again) is not kept
    np.testing.assert_array_equal(record_covariance(again)[1], kept[1])


def test_a_json_text_that_disagrees_with_its_pose_table_names_the_key(ur5):
    record = CalibrationRecord.from_calibration(*ur5[:2])
    half = dataclasses.replace(record.poses, **{f.name: getattr(record.poses, f.name)[:250]
                                                for f in dataclasses.fields(record.poses)})
    with pytest.raises(RecordFileError, match=r"<json>: key 'data.n_rows' is 500, but poses.csv holds 250"):
        CalibrationRecord.from_json(record.to_json(), poses=half, calibrated_urdf="", nominal_urdf="")


# --------------------------------------------------------------------------- one reader, one error


def _real(report: dict, **changes) -> str:
    """The written report.json with keys (dotted) replaced, or removed where the value is ...."""
    for key, value in changes.items():
        *parents, last = key.split("__")
        node = report
        for part in parents:
            node = node[part]
        if value is ...:
            del node[last]
        else:
            node[last] = value
    return json.dumps(report)


MALFORMED = {  # case: (report.json text, or changes to the real one; what the message says)
    "truncated": ('{"schema": "ta40-calib/calibration", "robot": {"tool_fr', "line 1: not valid JSON"),
    "{}": ("{}", "key 'schema' is missing"),
    "[]": ("[]", "must hold a JSON object"),
    "null": ("null", "must hold a JSON object"),
    "written before schemas": ({"schema": ..., "schema_version": ...}, "key 'schema' is missing"),
    "another schema": ({"schema": "pose-table"},
                       "key 'schema' is 'pose-table', not 'ta40-calib/calibration'"),
    "a newer version": ({"schema_version": 7}, "key 'schema_version' is 7, and this ta40-calib reads "
                                               "schema version 2, 3, 4, 5, 6 only"),
    "no instrument estimates": ({"instrument_estimates": ...}, "key 'instrument_estimates' is missing"),
    "a version as text": ({"schema_version": "2"}, "key 'schema_version' must be an integer, not '2'"),
    "no tool frame": ({"robot__tool_frame": ...}, "key 'robot.tool_frame' is missing"),
    "joints not a list": ({"robot__joints": "j1"}, "key 'robot.joints' must be a list"),
    "a count as text": ({"n_poses": "500"}, "key 'n_poses' must be an integer, not '500'"),
    "no estimates": ({"estimates": ...}, "key 'estimates' is missing"),
    "an estimate without std": ({"estimates__frame1.trans_x__std": ...},
                                "key 'estimates.frame1.trans_x.std' is missing"),
    "a bad rotation": ({"registration__rotation": [[1, 0], [0, 1]]},
                       "key 'registration.rotation' must have shape (3, 3), got (2, 2)"),
    "a flag as text": ({"converged": "yes"}, "key 'converged' must be true or false, not 'yes'"),
    "measurement as in version 1": ({"measurement": "point"}, "key 'measurement.noise' is missing"),
    "no model name": ({"model__name": ...}, "key 'model.name' is missing"),
    "model terms not a list": ({"model__terms": "none"}, "key 'model.terms' must be a list"),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_report_view_and_validate_refuse_a_malformed_report_json_with_the_same_line(
        tmp_path, written, capsys, case):
    content, expected = MALFORMED[case]
    cal = tmp_path / "cal"
    shutil.copytree(written, cal)
    path = cal / "report.json"
    path.write_text(content if isinstance(content, str) else _real(json.loads(path.read_text()), **content))
    errors = {}
    for command in (("validate", cal / "calibrated.urdf", UR5_DATA / "valid.csv"), ("report", cal),
                    ("view", cal, "--no-serve")):
        code = main([str(a) for a in command])
        err = capsys.readouterr().err
        assert code == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, (command, err)
        prefix = f"ta40-calib {command[0]}: error: "
        assert err.startswith(prefix), err
        errors[command[0]] = err[len(prefix):]
    assert len(set(errors.values())) == 1, errors
    message = errors["report"]
    assert message.startswith(f"{path}") and expected in message, message
    assert sorted(p.name for p in cal.iterdir()) == sorted(p.name for p in written.iterdir())  # nothing new


def test_the_reader_says_which_versions_it_reads(ur5):
    assert READ_VERSIONS == (2, 3, 4, 5, SCHEMA_VERSION)
    record = CalibrationRecord.from_calibration(*ur5[:2])
    old = record.to_json().replace(f'"schema_version": {SCHEMA_VERSION}', '"schema_version": 1')
    with pytest.raises(RecordFileError) as caught:
        CalibrationRecord.from_json(old, poses=record.poses, calibrated_urdf="", nominal_urdf="",
                                    source="old.json")
    assert caught.value.key == "schema_version" and caught.value.path == Path("old.json")
    assert str(caught.value).startswith("old.json: key 'schema_version' is 1, and this ta40-calib reads "
                                        "schema version 2, 3, 4, 5, 6 only")
    # versions 2 and 3 had no model: they read as a geometric calibration
    content = json.loads(record.to_json())
    content["schema_version"] = 3
    del content["model"]
    v3 = CalibrationRecord.from_json(json.dumps(content), poses=record.poses, calibrated_urdf="",
                                     nominal_urdf="", source="v3.json")
    assert v3.model.name == "geometric" and v3.model.candidates == ()


def test_a_version_2_record_is_read_with_no_instrument_estimates(ur5):
    """Version 3 only added instrument_estimates: a version 2 file (without it) reads as the
    same record."""
    record = CalibrationRecord.from_calibration(*ur5[:2])
    content = json.loads(record.to_json())
    assert content["instrument_estimates"] == {}
    del content["instrument_estimates"]
    content["schema_version"] = 2
    back = CalibrationRecord.from_json(json.dumps(content), poses=record.poses,
                                       calibrated_urdf=record.calibrated_urdf,
                                       nominal_urdf=record.nominal_urdf)
    assert back == record


def test_validate_of_a_urdf_reads_its_calibration_directory_whole(tmp_path, written, capsys):
    """A calibration directory is one thing (identification.integrity): validate of its URDF
    checks every file report.json records, the pose table included."""
    cal = tmp_path / "cal"
    shutil.copytree(written, cal)
    (cal / "poses.csv").unlink()
    assert read_robot_record(cal).tool_frame == "tool"
    code = main(["validate", str(cal / "calibrated.urdf"), str(UR5_DATA / "valid.csv"), "--json"])
    assert code == 2
    assert f"{cal / 'poses.csv'} is missing, and report.json records it" in capsys.readouterr().err


# --------------------------------------------------------------------------- drawn from memory


def test_a_report_of_a_calibration_in_memory_writes_only_the_report(tmp_path, ta40):
    robot, calibration, _ = ta40
    record = CalibrationRecord.from_calibration(robot, calibration)
    page = write_report(record, tmp_path / "rep")
    assert page == tmp_path / "rep" / "report.html"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]
    assert sorted(p.name for p in page.parent.iterdir()) == sorted([*FIGURES.values(), "report.html"])
    parsed = _parse(page)
    summary = dict((row[0], row[1]) for row in _body(parsed, "summary"))
    assert int(summary["poses in the fit (count)"]) == record.n_poses
    assert float(summary["RMS residual after (mm)"]) == pytest.approx(record.residuals.rms_mm, rel=1e-3)
    assert [int(r[0]) for r in _body(parsed, "outliers")] == list(OUTLIER_ROWS)
    text = page.read_text(encoding="utf-8")
    assert "drawn from a calibration in memory" in text and "<iframe" not in text
    again = write_report(calibration, tmp_path / "rep", force=True)  # a Calibration itself will do
    assert again == page and sorted(p.name for p in tmp_path.iterdir()) == ["rep"]
    with pytest.raises(Exception, match="give out_dir"):
        write_report(record)


def test_a_scene_and_a_validation_of_a_calibration_in_memory_write_nothing_else(tmp_path, ur5):
    from identification.scene import write_scene_html

    robot, calibration, valid = ur5
    record = CalibrationRecord.from_calibration(robot, calibration)
    check = validate(record, valid)
    in_memory = np.linalg.norm(calibration.result.predict_mm(valid.q_rad) - valid.positions_mm, axis=1)
    assert check.after["rms_mm"] == pytest.approx(np.sqrt(np.mean(in_memory**2)), abs=1e-9)
    assert check == validate(calibration, valid, robot)
    assert list(tmp_path.iterdir()) == []
    written = write_scene_html(record, tmp_path / "scene.html")
    assert written.scene.n_poses == 500 and written.scene.source == "<calibration in memory>"
    page = write_report(record, tmp_path / "rep", scene=written.path)
    assert _parse(page).sources["iframe"] == ["scene.html"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep", "scene.html"]


def test_a_validation_from_the_directory_is_its_complete_model_and_from_its_urdf_that_file(
        written, ur5, capsys):
    _, _, valid = ur5
    check = validate(written, valid)
    assert check == validate(CalibrationRecord.read(written), valid)
    of_urdf = validate(written / "calibrated.urdf", valid)
    assert (check.evaluated, of_urdf.evaluated) == ("model.json", "urdf")
    assert of_urdf.after == of_urdf.after_urdf == check.after_urdf and of_urdf.before == check.before
    assert of_urdf.after_complete == check.after_complete == check.after
    for given, evaluated in ((written, check), (written / "calibrated.urdf", of_urdf)):  # the CLI: either
        assert main(["validate", str(given), str(UR5_DATA / "valid.csv"), "--json"]) == 0
        assert json.loads(capsys.readouterr().out) == {
            "n_poses": 500, "model": "geometric", "measurement": "point", "unit": "mm", "n_readings": None,
            "before": check.before, "after": evaluated.after, "after_urdf": check.after_urdf,
            "evaluated": evaluated.evaluated, "after_complete": check.after_complete}
    # a geometric model.json predicts what its calibrated.urdf does
    assert check.after == pytest.approx(check.after_urdf, rel=1e-9)


# --------------------------------------------------------------------------- the page escapes


HOSTILE = "<script>alert('calibrated')</script>"


def test_the_page_shows_markup_in_file_names_as_text(tmp_path, ta40):
    robot, calibration, experiment = ta40
    folder = tmp_path / "<img src=x onerror=alert(1)>"
    folder.mkdir()
    data_file = folder / "data.csv"
    write_measurements(data_file, calibration.data)
    data = read_measurements(data_file, 6)
    hostile_robot = Robot(robot.model, robot.tool_frame, f"{HOSTILE}.urdf", robot.urdf)
    record = CalibrationRecord.from_calibration(hostile_robot, calibrate_measurements(robot, data,
                                                                                      model="geometric"))
    assert record.data.file == str(data_file) and record.robot.urdf == f"{HOSTILE}.urdf"
    page = write_report(record, tmp_path / "rep")
    text = page.read_text(encoding="utf-8")
    parsed = _parse(page)
    assert "<script" not in text and "<img src=x" not in text
    assert parsed.sources["script"] == [] and sorted(parsed.sources["img"]) == sorted(FIGURES.values())
    assert html.escape(f"{HOSTILE}.urdf", quote=False) in text  # &lt;script&gt;alert('calibrated')...
    assert html.escape(str(data_file), quote=False) in text
    assert any(str(data_file) in w for w in record.warnings)  # the warnings name the file too
    assert all(html.escape(w, quote=False) in text for w in record.warnings)


def test_the_page_shows_every_candidate_model_with_its_cross_validation_and_the_choice(tmp_path, ur5_auto):
    robot, calibration, _ = ur5_auto
    record = CalibrationRecord.from_calibration(robot, calibration)
    page = write_report(record, tmp_path / "report")
    rows = _body(_parse(page), "model-candidates")
    selection = calibration.selection
    assert [row[0] for row in rows] == [c.name for c in selection.candidates]
    for row, c in zip(rows, selection.candidates):
        assert float(row[2]) == pytest.approx(c.cv_rms, rel=1e-3)
        assert float(row[3]) == pytest.approx(c.cv_se, rel=1e-3)
    assert [row[0] for row in rows if row[4] == "chosen"] == [selection.chosen]
    # the identifiable grid holds the frames; the joint terms are listed by the model section
    grid = _body(_parse(page), "identifiable")
    assert all(row[0].startswith("frame") for row in grid)


def test_a_camera_fit_that_did_not_converge_is_refused_in_pixels_not_as_another_robot():
    """The refusal of an unconverged fit states its residual in the fit's unit: a camera's 232 px
    were printed as "232 mm" and blamed on another robot's data (whose bound is in mm)."""
    from types import SimpleNamespace

    from identification.data import DataFileError
    from identification.instruments import CameraIntrinsics, CameraMeasurement
    from identification.record.build import record_fields
    from ta40_pin import load_ta40

    robot = load_ta40()
    em = ErrorModel(robot)
    for measurement, unit, cause in ((CameraMeasurement(CameraIntrinsics.ideal()), "px", "ill-conditioned"),
                                     (None, "mm", "another robot")):
        result = SimpleNamespace(converged=False, message="stopped after 10 evaluations",
                                 rms_residual_mm=232.0, error_model=em, condition_number=10.0,
                                 measurement=measurement or SimpleNamespace(sigma_unit="mm"))
        calibration = SimpleNamespace(result=result, data=SimpleNamespace(source="pixels.csv"))
        expected = rf"last RMS residual 232 {unit}; .*{cause}.*Nothing was written"
        with pytest.raises(DataFileError, match=expected):
            record_fields(robot, calibration)
