"""The HTML report: written for real calibrations, complete, and whole or not at all."""

from __future__ import annotations

import html
import json
import re
import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import pytest

from identification.data import MeasurementSet, write_measurements
from identification.kinematic_errors import ErrorModel
from identification.outputs import OutputExistsError
from identification.record import RecordFileError, read_calibration
from identification.report import FIGURES, write_report
from identification.simulation import simulate
from ta40_pin import load_ta40
from ta40_pin.errors import CalibrationError

from .conftest import UR5_DATA
from .test_cli import run

OUTLIER_ROWS = (5, 17, 42)  # 1-based data rows displaced by several mm
DUPLICATED_ROW = 11


class _Tables(HTMLParser):
    """Cell texts of every <table id=...>, row by row; the src of every <img> and <iframe>."""

    def __init__(self):
        super().__init__()
        self.tables: dict[str, list[list[str]]] = {}
        self.sources: dict[str, list[str]] = {"img": [], "iframe": [], "link": [], "script": []}
        self._table = None
        self._cell = None

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "table":
            self._table = self.tables.setdefault(attrs.get("id", ""), [])
        elif tag == "tr" and self._table is not None:
            self._table.append([])
        elif tag in ("td", "th") and self._table is not None:
            self._cell = []
        elif tag in self.sources:
            self.sources[tag].append(attrs.get("src") or attrs.get("href") or "")

    def handle_endtag(self, tag):
        if tag == "table":
            self._table = None
        elif tag in ("td", "th") and self._cell is not None:
            self._table[-1].append("".join(self._cell).strip())
            self._cell = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def _parse(page: Path) -> _Tables:
    parser = _Tables()
    parser.feed(page.read_text(encoding="utf-8"))
    return parser


def _body(parser: _Tables, table_id: str) -> list[list[str]]:
    assert table_id in parser.tables, f"no table {table_id!r} in the page"
    return parser.tables[table_id][1:]  # without the header row


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "demo"
    code, _, err = run("demo", "--out", out)
    assert code == 0, err
    return out / "calibration"


@pytest.fixture(scope="module")
def ur5_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("ur5") / "ur5"
    code, _, err = run("calibrate", UR5_DATA / "calib.csv", "--urdf", UR5_DATA / "robot.urdf", "--out", out)
    assert code == 0, err
    return out


@pytest.fixture(scope="module")
def messy_dir(tmp_path_factory):
    """A TA-40 whose joint 2 never moved, with three gross outliers and a duplicated row.

    The CSV starts with a comment line and a header, so data row r is file line r + 2.
    """
    base = tmp_path_factory.mktemp("messy")
    em = ErrorModel(load_ta40())
    ex = simulate(em, n_poses=80, n_heldout=1, seed=3)
    q = ex.calibration.q_rad.copy()
    q[:, 1] = 0.4
    rng = np.random.default_rng(1)
    measured = ex.instrument.apply(em.positions_mm(ex.true_x, q)) + rng.normal(0.0, 0.05, (len(q), 3))
    measured[[r - 1 for r in OUTLIER_ROWS]] += [[5.0, 0.0, 0.0], [0.0, -4.0, 0.0], [0.0, 3.0, 3.0]]
    q = np.vstack([q, q[DUPLICATED_ROW - 1]])
    measured = np.vstack([measured, measured[DUPLICATED_ROW - 1]])
    write_measurements(base / "data.csv", MeasurementSet(q, measured), "joint 2 frozen at 0.4 rad")
    code, _, err = run("calibrate", base / "data.csv", "--out", base / "cal", "--fix-unobservable")
    assert code == 0, err
    return base / "cal"


@pytest.fixture(scope="module")
def reports(demo_dir, ur5_dir, messy_dir):
    return {name: (d, write_report(d)) for name, d in
            (("demo", demo_dir), ("ur5", ur5_dir), ("messy", messy_dir))}


CASES = ["demo", "ur5", "messy"]


SVG = "{http://www.w3.org/2000/svg}"


@pytest.mark.parametrize("case", CASES)
def test_the_report_is_a_page_and_valid_nontrivial_svgs_in_one_folder(reports, case):
    """Each figure is an SVG file that parses, of a fair size, with many marks drawn and
    its axes labelled with units."""
    calibration_dir, page = reports[case]
    assert page == calibration_dir / "report" / "report.html"
    assert sorted(p.name for p in page.parent.iterdir()) == sorted([*FIGURES.values(), "report.html"])
    parsed = _parse(page)
    assert sorted(parsed.sources["img"]) == sorted(FIGURES.values())
    for name in FIGURES.values():
        root = ElementTree.parse(page.parent / name).getroot()
        assert root.tag == f"{SVG}svg"
        assert float(root.get("width")) >= 600 and float(root.get("height")) >= 300
        plots = [g for g in root.iter(f"{SVG}g") if g.get("clip-path")]  # what is drawn inside the axes
        assert plots and all(len(g) for g in plots), f"{name}: an empty axes"
        points = sum(len(re.findall(r"-?\d+(?:\.\d+)?", " ".join((e.get("d") or e.get("points") or "")
                                                                   for e in g.iter())))
                     + sum(1 for e in g.iter() if e.tag in (f"{SVG}circle", f"{SVG}rect"))  # dots, bars
                     for g in plots)  # the numbers of paths and lines
        assert points > 20, f"{name} is (nearly) blank"
        texts = ["".join(e.itertext()) for e in root.iter(f"{SVG}text")]
        assert any("(mm" in t or "(dimensionless)" in t for t in texts), (name, texts)


@pytest.mark.parametrize("case", CASES)
def test_the_page_needs_no_network_and_no_file_outside_its_folder(reports, case):
    _, page = reports[case]
    text = page.read_text(encoding="utf-8")
    parsed = _parse(page)
    assert "http://" not in text and "https://" not in text
    assert parsed.sources["link"] == [] and parsed.sources["script"] == []
    assert "<style>" in text
    for src in parsed.sources["img"] + parsed.sources["iframe"]:
        assert "/" not in src and (page.parent / src).is_file()


@pytest.mark.parametrize("case", CASES)
def test_every_eliminated_parameter_is_listed_with_its_rule_and_what_absorbs_it(reports, case):
    calibration_dir, page = reports[case]
    report = json.loads((calibration_dir / "report.json").read_text())
    rows = {row[0]: row for row in _body(_parse(page), "eliminated")}
    assert set(rows) == {e["parameter"] for e in report["eliminated"]}
    for e in report["eliminated"]:
        assert rows[e["parameter"]][1] == e["rule"]
        for term in e["absorbed_by"]:
            assert term["parameter"] in rows[e["parameter"]][2]
    assert html.escape(report["eliminated"][0]["rule"], quote=False) in page.read_text(encoding="utf-8")


@pytest.mark.parametrize("case", CASES)
def test_the_observability_indices_are_shown_with_their_definitions(reports, case):
    calibration_dir, page = reports[case]
    observability = json.loads((calibration_dir / "report.json").read_text())["observability"]
    rows = {row[0]: row for row in _body(_parse(page), "observability")}
    assert set(rows) == {"O1", "O2", "O3", "O4", "O5"}
    for name, value in observability["indices"].items():
        assert float(rows[name][1]) == pytest.approx(value, rel=1e-5)
        assert rows[name][2] == observability["definitions"][name]


@pytest.mark.parametrize("case", CASES)
def test_the_estimates_are_in_mm_and_mrad_with_their_std(reports, case):
    calibration_dir, page = reports[case]
    estimates = json.loads((calibration_dir / "report.json").read_text())["estimates"]
    parsed = _parse(page)
    shown = {row[0]: row for row in _body(parsed, "estimates-mm") + _body(parsed, "estimates-mrad")}
    assert set(shown) == set(estimates)
    assert parsed.tables["estimates-mm"][0][1] == "value (mm)"
    assert parsed.tables["estimates-mrad"][0][1] == "value (mrad)"
    for name, e in estimates.items():
        factor = 1e3 if e["unit"] == "rad" else 1.0
        assert float(shown[name][1]) == pytest.approx(e["value"] * factor, rel=1e-3)
        assert float(shown[name][2]) == pytest.approx(e["std"] * factor, rel=1e-3)


@pytest.mark.parametrize("case", CASES)
def test_the_summary_numbers_match_report_json(reports, case):
    calibration_dir, page = reports[case]
    report = json.loads((calibration_dir / "report.json").read_text())
    parsed = _parse(page)
    summary = dict((row[0], row[1]) for row in _body(parsed, "summary"))
    assert int(summary["poses in the fit (count)"]) == report["n_poses"]
    assert float(summary["RMS residual after (mm)"]) == pytest.approx(report["rms_residual_mm"], rel=1e-3)
    assert float(summary["max residual after (mm)"]) == pytest.approx(report["max_residual_mm"], rel=1e-3)
    assert float(summary["condition number of the scaled Jacobian (dimensionless)"]) == pytest.approx(
        report["condition_number"], rel=1e-3)
    assert summary["converged"] == "yes"
    fit, every = _body(parsed, "before-after")
    # The calibrated model over the poses of the fit is the solver's residual.
    assert float(fit[3]) == pytest.approx(report["rms_residual_mm"], rel=1e-3)
    assert float(every[1]) == pytest.approx(report["nominal_registered_rms_mm"], rel=1e-3)
    assert float(fit[1]) > 5 * float(fit[3])  # calibration helped


@pytest.mark.parametrize("case", CASES)
def test_every_table_header_with_numbers_states_a_unit(reports, case):
    _, page = reports[case]
    parsed = _parse(page)
    numeric_columns = {"before-after": slice(None), "estimates-mm": slice(1, None),
                       "estimates-mrad": slice(1, None), "observability": slice(1, 2),
                       "identifiable": slice(1, None), "summary": slice(0, 1)}
    if "outliers" in parsed.tables:
        numeric_columns["outliers"] = slice(None)
    for table_id, columns in numeric_columns.items():
        for header in parsed.tables[table_id][0][columns]:
            assert "(" in header and header.endswith(")"), (table_id, header)


def test_outliers_warnings_and_fixed_parameters_are_reported(reports):
    calibration_dir, page = reports["messy"]
    report = json.loads((calibration_dir / "report.json").read_text())
    assert [o["row"] for o in report["outliers"]] == list(OUTLIER_ROWS)
    parsed = _parse(page)
    rows = _body(parsed, "outliers")
    assert [int(r[0]) for r in rows] == list(OUTLIER_ROWS)
    assert [int(r[1]) for r in rows] == [r + 2 for r in OUTLIER_ROWS]  # comment line + header
    for shown, outlier in zip(rows, report["outliers"]):
        assert float(shown[2]) == pytest.approx(outlier["distance_mm"], rel=1e-3)
    text = page.read_text(encoding="utf-8")
    assert report["warnings"] and all(html.escape(w, quote=False) in text for w in report["warnings"])
    assert "duplicated rows" in text
    assert report["fixed_parameters"]
    grid = {row[0]: row for row in _body(parsed, "identifiable")}
    eliminated = {row[0]: row for row in _body(parsed, "eliminated")}
    for name in report["fixed_parameters"]:
        assert name in text
        frame, error = name.split(".")
        column = [h.split(" ")[0] for h in parsed.tables["identifiable"][0]].index(error)
        assert grid[frame][column] == "fixed (nominal)"
        assert eliminated[name][2] == "nothing: kept at nominal"


def test_clean_data_report_no_outliers(reports):
    calibration_dir, page = reports["ur5"]
    assert json.loads((calibration_dir / "report.json").read_text())["outliers"] == []
    parsed = _parse(page)
    assert "outliers" not in parsed.tables
    assert "0 data rows left out." in page.read_text(encoding="utf-8")


def test_a_calibration_without_outlier_rejection_says_so(tmp_path, demo_dir):
    out = tmp_path / "cal"
    code, _, err = run("calibrate", demo_dir.parent / "data" / "calibration.csv", "--out", out,
                       "--no-outlier-rejection")
    assert code == 0, err
    page = write_report(out)
    summary = dict((row[0], row[1]) for row in _body(_parse(page), "summary"))
    assert summary["outlier rejection"] == "off"
    assert "Outlier rejection was off: every data row is in the fit." in page.read_text(encoding="utf-8")


def test_without_a_scene_the_page_says_which_command_makes_it(reports):
    calibration_dir, page = reports["demo"]
    text = page.read_text(encoding="utf-8")
    assert "<iframe" not in text
    assert f"ta40-calib view {calibration_dir} --no-serve" in text


def test_a_scene_next_to_report_json_is_embedded(tmp_path, demo_dir):
    calibration_dir = tmp_path / "cal"
    shutil.copytree(demo_dir, calibration_dir, ignore=shutil.ignore_patterns("report"))
    scene = "<!DOCTYPE html><html><body><p>a meshcat scene</p></body></html>\n"
    (calibration_dir / "scene.html").write_text(scene)
    page = write_report(calibration_dir)
    assert _parse(page).sources["iframe"] == ["scene.html"]
    assert (page.parent / "scene.html").read_text() == scene
    assert "--no-serve" not in page.read_text(encoding="utf-8")


def test_an_existing_report_is_refused_unless_force(tmp_path, demo_dir):
    calibration_dir = tmp_path / "cal"
    shutil.copytree(demo_dir, calibration_dir, ignore=shutil.ignore_patterns("report"))
    page = write_report(calibration_dir)
    page.write_text("an older report")
    with pytest.raises(OutputExistsError, match="report already exists: pass force=True"):
        write_report(calibration_dir)
    assert page.read_text() == "an older report"
    assert write_report(calibration_dir, force=True) == page
    assert "Observability" in page.read_text(encoding="utf-8")
    assert sorted(p.name for p in calibration_dir.iterdir()) == [
        "calibrated.urdf", "model.json", "nominal.urdf", "poses.csv", "report", "report.json",
        "ta40_calibrated_dh.urdf"]


@pytest.mark.parametrize("key", ["observability.indices", "poses.file", "eliminated", "sigma_mm"])
def test_a_report_json_missing_a_key_names_file_and_key_and_writes_nothing(tmp_path, demo_dir, key):
    calibration_dir = tmp_path / "cal"
    shutil.copytree(demo_dir, calibration_dir, ignore=shutil.ignore_patterns("report"))
    path = calibration_dir / "report.json"
    report = json.loads(path.read_text())
    *parents, last = key.split(".")
    node = report
    for part in parents:
        node = node[part]
    del node[last]
    path.write_text(json.dumps(report))
    with pytest.raises(RecordFileError) as caught:
        write_report(calibration_dir)
    assert isinstance(caught.value, CalibrationError)
    assert str(path) in str(caught.value) and repr(key) in str(caught.value)
    assert sorted(p.name for p in calibration_dir.iterdir()) == [
        "calibrated.urdf", "model.json", "nominal.urdf", "poses.csv", "report.json",
        "ta40_calibrated_dh.urdf"]


def test_malformed_values_name_the_key(tmp_path, demo_dir):
    calibration_dir = tmp_path / "cal"
    shutil.copytree(demo_dir, calibration_dir, ignore=shutil.ignore_patterns("report"))
    path = calibration_dir / "report.json"
    poses = calibration_dir / "poses.csv"
    lines = poses.read_text().splitlines()
    lines[4] = lines[4].rsplit(",", 2)[0]  # data row 4 loses two cells (accepted: the parser names it)
    poses.write_text("\n".join(lines) + "\n")
    with pytest.raises(CalibrationError, match=rf"{poses}: not a table of \d+ numbers per line"):
        read_calibration(calibration_dir, accept_modified=True)
    lines[4] = lines[4] + ",x,0"
    poses.write_text("\n".join(lines) + "\n")
    with pytest.raises(CalibrationError, match=r"could not convert string 'x'"):
        read_calibration(calibration_dir, accept_modified=True)
    poses.write_text(lines[0].replace("calibrated_x_mm", "predicted_x_mm") + "\n")
    with pytest.raises(CalibrationError,
                       match=r"line 1: the header must be .* \(no column 'calibrated_x_mm'\)"):
        read_calibration(calibration_dir, accept_modified=True)
    poses.unlink()
    with pytest.raises(CalibrationError, match=rf"{poses}: not found \(report.json names it\)"):
        read_calibration(calibration_dir, accept_modified=True)
    path.write_text("{not json")
    with pytest.raises(CalibrationError, match="line 1: not valid JSON"):
        write_report(calibration_dir)
    path.unlink()
    with pytest.raises(CalibrationError, match="report.json not found"):
        write_report(calibration_dir)
    assert not (calibration_dir / "report").exists()


def test_an_error_while_drawing_leaves_no_report_and_no_temporary_files(tmp_path, demo_dir, monkeypatch):
    import identification.report.figures as figures

    calibration_dir = tmp_path / "cal"
    shutil.copytree(demo_dir, calibration_dir, ignore=shutil.ignore_patterns("report"))
    before = sorted(p.name for p in calibration_dir.iterdir())

    def broken(report, path):
        raise RuntimeError("disk full")

    monkeypatch.setitem(figures.PLOTS, "estimates", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        write_report(calibration_dir)
    assert sorted(p.name for p in calibration_dir.iterdir()) == before
    monkeypatch.undo()
    page = write_report(calibration_dir)
    page.write_text("the previous report")
    monkeypatch.setitem(figures.PLOTS, "estimates", broken)
    with pytest.raises(RuntimeError):
        write_report(calibration_dir, force=True)
    assert page.read_text() == "the previous report"  # a failed replacement keeps the old one
    assert sorted(p.name for p in calibration_dir.iterdir()) == sorted([*before, "report"])


def test_writing_a_report_imports_no_plotting_library(tmp_path, demo_dir):
    """The figures are SVG text written from numpy: no matplotlib (0.5-1 s of import), no PIL."""
    shutil.copytree(demo_dir, tmp_path / "cal", ignore=shutil.ignore_patterns("report"))
    code = ("import sys; from identification.report import write_report; "
            f"write_report({str(tmp_path / 'cal')!r}); "
            "print('matplotlib' in sys.modules or 'PIL' in sys.modules)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          cwd=Path(__file__).resolve().parent.parent)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "False"


def test_report_command_writes_the_page(tmp_path):
    assert run("simulate", "--out", tmp_path / "sim", "--poses", "40")[0] == 0
    assert run("calibrate", tmp_path / "sim" / "calibration.csv", "--out", tmp_path / "cal")[0] == 0
    code, out, err = run("report", tmp_path / "cal")
    assert code == 0, err
    assert (tmp_path / "cal" / "report" / "report.html").exists()
    assert (tmp_path / "cal" / "scene.html").exists()  # exported first, then embedded
    assert "scene.html" in (tmp_path / "cal" / "report" / "report.html").read_text()
    code, _, err = run("report", tmp_path / "cal")
    assert code == 2 and "--force" in err


def test_a_scene_that_fails_is_one_line_of_error_and_nothing_is_written(tmp_path, demo_dir, monkeypatch,
                                                                        capsys):
    """A scene that cannot be written is the usual one line of error (exit 2), and neither the
    scene nor the report is left behind."""
    import identification.scene
    from identification.cli import main

    calibration_dir = tmp_path / "cal"
    shutil.copytree(demo_dir, calibration_dir, ignore=shutil.ignore_patterns("report", "scene.html"))

    def broken(record, path, **options):
        raise CalibrationError("no room for the scene")

    monkeypatch.setattr(identification.scene, "write_scene_html", broken)
    assert main(["report", str(calibration_dir)]) == 2
    assert capsys.readouterr().err.splitlines() == ["ta40-calib report: error: no room for the scene"]
    before = sorted(p.name for p in demo_dir.iterdir() if p.name not in ("report", "scene.html"))
    assert sorted(p.name for p in calibration_dir.iterdir()) == before


def test_the_page_template_is_package_data_so_that_every_install_has_it():
    """An editable install finds the template in the source tree; a wheel carries only
    what pyproject.toml declares (checked by hand with `pip install . --target DIR`)."""
    from importlib.resources import files

    tomllib = pytest.importorskip("tomllib")  # Python 3.11+

    template = files("identification.report") / "templates" / "report.html.j2"
    assert template.is_file()
    pyproject = tomllib.loads((Path(__file__).resolve().parent.parent / "pyproject.toml").read_text())
    patterns = pyproject["tool"]["setuptools"]["package-data"]["identification.report"]
    assert any(Path("templates", template.name).match(p) for p in patterns)


def test_a_pose_report_says_which_numbers_are_positions_and_which_are_in_sigma(tmp_path):
    """A pose's residual rows mix mm and rad: the report's mm are positions only, and the
    robust fit's distances and threshold are multiples of the stated noise, not mm."""
    from identification.metrics import rms
    from identification.record import CalibrationRecord
    from identification.workflow import calibrate_measurements

    robot = load_ta40()
    ex = simulate(ErrorModel(robot), n_poses=60, n_heldout=1, noise_mm=0.05, seed=4, measurement="pose")
    data = ex.calibration
    positions = data.positions_mm.copy()
    positions[[r - 1 for r in OUTLIER_ROWS]] += [[5.0, 0.0, 0.0], [0.0, -4.0, 0.0], [0.0, 3.0, 3.0]]
    data = MeasurementSet.poses(data.q_rad, positions, data.orientations_xyzw, "pose.csv")
    calibration = calibrate_measurements(robot, data, model="geometric")
    record = CalibrationRecord.from_calibration(robot, calibration)
    assert record.measurement.distance_unit == "sigma" and not record.measurement.position_only
    assert sorted(o.row for o in record.outliers) == list(OUTLIER_ROWS)

    page = write_report(record, tmp_path / "report")
    parsed = _parse(page)
    summary = dict((row[0], row[1]) for row in _body(parsed, "summary"))
    inliers = ~record.poses.outlier
    position_rms = rms((record.poses.calibrated_mm - record.poses.measured_mm)[inliers])
    assert float(summary["RMS position residual after (mm)"]) == pytest.approx(position_rms, rel=1e-3)
    assert "RMS residual after (mm)" not in summary
    rejection = summary["outlier rejection"]
    assert rejection.endswith("sigma") and " mm" not in rejection, rejection
    assert parsed.tables["outliers"][0][-1] == "distance to the robust fit (sigma)"
    threshold = record.outlier_rejection.threshold_mm
    assert all(o.distance_mm > threshold for o in record.outliers)  # the same unit as the threshold


# ---- what a newcomer hit (issue 20) -------------------------------------------------------------

def test_every_column_of_the_model_selection_table_has_a_header(reports):
    _, page = reports["messy"]  # calibrated with --model auto: a table of the candidates
    headers = _parse(page).tables["model-candidates"][0]
    assert all(headers) and "status" in headers, headers


def test_the_iso9283_coordinates_are_millimetres_to_a_tenth(reports):
    """Not one significant digit ('centre 1e+03, 0, 0 mm')."""
    _, page = reports["demo"]
    text = page.read_text(encoding="utf-8")
    centre = re.search(r"centre (\S+), (\S+), (\S+) mm \(robot base frame\), side (\S+) mm", text)
    assert centre is not None and all(re.fullmatch(r"-?\d+\.\d", v) for v in centre.groups()), centre
    assert "e+" not in centre.group(0) and "-0.0," not in centre.group(0)
    for row in _body(_parse(page), "iso9283"):
        assert all(re.fullmatch(r"-?\d+\.\d", v) for v in row[1:4]), row


def _charts(monkeypatch) -> list:
    """The charts the figures module draws from now on (as data, before their SVG)."""
    from identification.report import figures

    drawn = []
    make = figures._figure
    monkeypatch.setattr(figures, "_figure", lambda *size: drawn.append(make(*size)) or drawn[-1])
    return drawn


@pytest.mark.parametrize("plot", ["histograms", "per_pose"])
def test_no_line_runs_through_a_legend(messy_dir, monkeypatch, tmp_path, plot):
    """The max and threshold lines are drawn inside the axes; each legend lies outside them,
    clear of the title beside it."""
    from identification.report import figures

    drawn = _charts(monkeypatch)
    figures.PLOTS[plot](read_calibration(messy_dir), tmp_path / "figure.svg")
    (fig,) = drawn
    fig.svg()  # places the legends and titles
    legends = [ax for ax in fig.axes if ax.legend]
    assert legends
    for ax in legends:
        left, top, right, bottom = ax.legend_box
        assert bottom <= ax.top, (plot, ax.legend_box, ax.top)  # above the axes
        t_left, t_top, t_right, t_bottom = ax.title_box
        assert right <= t_left or left >= t_right or bottom <= t_top or top >= t_bottom, (plot, ax.title)


# ---- the per-row figure at every size (issue 22) ------------------------------------------------

def _per_pose_axes(record, monkeypatch, tmp_path):
    from identification.report import figures

    drawn = _charts(monkeypatch)
    figures.plot_per_pose(record, tmp_path / "per_pose.svg")
    (fig,) = drawn
    return fig.axes


def test_the_per_row_bars_draw_every_row_and_every_outlier_red(messy_dir, monkeypatch, tmp_path):
    """One filled step outline for the inliers' bars (not a shape per row), the outliers'
    bars on top: each row's bar at its distance, every outlier's red and marked."""
    from identification.report.figures import _OUTLIER

    record = read_calibration(messy_dir)
    flags = record.poses.outlier
    assert flags.any() and (~flags).any()
    rows = np.arange(1, len(flags) + 1)
    for ax, dist in zip(_per_pose_axes(record, monkeypatch, tmp_path),
                        (record.poses.nominal_distance_mm, record.poses.calibrated_distance_mm)):
        (steps,) = [m for m in ax.marks if m.kind == "steps"]
        np.testing.assert_array_equal(steps.y, np.where(flags, 0.0, dist))
        np.testing.assert_array_equal(steps.extra, np.append(rows - 0.5, rows[-1] + 0.5))
        (red,) = [m for m in ax.marks if m.kind == "bars"]
        assert red.style["color"] == _OUTLIER
        np.testing.assert_array_equal(red.x, rows[flags])
        np.testing.assert_array_equal(red.y, dist[flags])
        np.testing.assert_array_equal(red.extra, 1.0)
        (marks,) = [m for m in ax.marks if m.style.get("marker") == "v"]
        np.testing.assert_array_equal(marks.x, rows[flags])


def test_past_the_bars_every_outlier_is_marked_and_every_bins_extremes_kept(messy_dir, monkeypatch,
                                                                           tmp_path):
    """The summary of many rows (a band per bin) keeps the largest distance of each bin and
    marks every outlier at its row and distance."""
    from identification.report import figures

    monkeypatch.setattr(figures, "PER_POSE_BARS", 10)
    monkeypatch.setattr(figures, "PER_POSE_BINS", 7)
    record = read_calibration(messy_dir)
    flags = record.poses.outlier
    rows = np.arange(1, len(flags) + 1)
    edges = np.linspace(0, len(rows), 8).round().astype(int)
    for ax, dist in zip(_per_pose_axes(record, monkeypatch, tmp_path),
                        (record.poses.nominal_distance_mm, record.poses.calibrated_distance_mm)):
        (marks,) = [m for m in ax.marks if m.style.get("marker") == "v"]
        np.testing.assert_array_equal(marks.x, rows[flags])
        np.testing.assert_array_equal(marks.y, dist[flags])
        (band,) = [m for m in ax.marks if m.kind == "band"]
        np.testing.assert_array_equal(band.extra, [dist[a:b].max() for a, b in zip(edges[:-1], edges[1:])])
        np.testing.assert_array_equal(band.y, [dist[a:b].min() for a, b in zip(edges[:-1], edges[1:])])
        assert not [m for m in ax.marks if m.kind in ("steps", "bars")]  # no bar per row


def test_a_browser_draws_each_outlier_red_and_the_other_rows_blue(reports, tmp_path):
    """Headless Chromium's picture of the messy calibration's per-row figure (an SVG the page
    shows as an image): red outlier bars and blue bars of the fit's rows, on white."""
    from PIL import Image

    from identification.report.figures import _AFTER, _OUTLIER
    from ta40_pin.viewer import chromium, snapshot_png

    if chromium() is None:
        pytest.skip("chromium is not installed")
    _, page = reports["messy"]
    png = snapshot_png(page.parent / FIGURES["per_pose"], tmp_path / "per_pose.png", (1100, 572),
                       tmp_path / "profile")
    image = np.asarray(Image.open(png).convert("RGB")).astype(int)

    def share(colour: str) -> float:
        rgb = np.array([int(colour[i:i + 2], 16) for i in (1, 3, 5)])
        return float((np.abs(image - rgb).max(axis=2) < 40).mean())

    assert share("#ffffff") > 0.3
    assert share(_AFTER) > 0.03 and share(_OUTLIER) > 0.005, (share(_AFTER), share(_OUTLIER))


# ---- figures of a record whose std is inf or NaN ------------------------------------------------

def _coordinates_are_finite(svg: str) -> None:
    """Every attribute of every element of ``svg`` (XML) is free of 'nan' and 'inf'."""
    for element in ElementTree.fromstring(svg).iter():
        for key, value in element.attrib.items():
            assert not re.search(r"nan|inf", value, re.I), (element.tag, key, value)


@pytest.mark.parametrize("std", [np.inf, np.nan])
def test_an_estimate_whose_std_is_inf_or_nan_is_drawn_with_finite_coordinates(messy_dir, tmp_path, std):
    """A parameter that planes cannot see has an infinite std (condition number inf): its
    marker is drawn, its error bar is not a path through 'inf' (nor 'nan')."""
    import dataclasses

    from identification.report import figures

    record = read_calibration(messy_dir)
    estimates = tuple(dataclasses.replace(e, std=std) if i % 3 == 0 else e
                      for i, e in enumerate(record.estimates))
    figures.plot_estimates(dataclasses.replace(record, estimates=estimates), tmp_path / "estimates.svg")
    _coordinates_are_finite((tmp_path / "estimates.svg").read_text())


def test_a_line_or_markers_through_nan_values_have_finite_coordinates():
    from identification.report.svg import Chart

    chart = Chart(400, 300)
    (ax,) = chart.grid(1, 1, 40, 10, 30, 10)
    x = np.array([0.0, 1.0, np.nan, 3.0, 4.0])
    ax.add("line", x, [1.0, np.inf, 2.0, 3.0, np.nan], color="black", marker="o")
    ax.add("dots", x, [1.0, 2.0, 3.0, np.nan, 5.0], color="black")
    ax.add("yerr", x, [1.0, 2.0, 3.0, 4.0, 5.0], extra=[0.1, np.inf, 0.1, np.nan, 0.2], color="black")
    _coordinates_are_finite(chart.svg())


def _many_units(record):
    """``record`` with estimates in six units (a generalized model's wrench terms), long names."""
    import dataclasses

    from identification.record.values import Estimate

    units = ["mm", "rad", "mm/(N m)", "mm/N", "rad/(N m)", "rad/N"]
    extra = tuple(Estimate(f"frame{i % 7}.trans_x_per_mx_{i}", 1e-4 * i, 1e-5, units[i % 6])
                  for i in range(60))
    return dataclasses.replace(record, estimates=record.estimates + extra)


def test_estimates_in_many_units_each_get_a_panel_wide_enough_to_read(messy_dir, monkeypatch, tmp_path):
    """Six groups of estimates with long names: every panel keeps a readable width (it was
    -0.7 px: the names' margins took the whole figure), its title names its unit once."""
    from identification.report import figures

    drawn = _charts(monkeypatch)
    figures.plot_estimates(_many_units(read_calibration(messy_dir)), tmp_path / "estimates.svg")
    (fig,) = drawn
    assert len(fig.axes) == 6
    for ax in fig.axes:
        assert ax.width >= 1.5 * figures.DPI, (ax.title, ax.width)
        assert ax.left + ax.width <= fig.width
    assert [ax.title for ax in fig.axes][2:] == ["other (mm/(N m))", "other (mm/N)", "other (rad/(N m))",
                                                 "other (rad/N)"]


def test_the_estimates_tables_headings_keep_the_units_case(messy_dir, tmp_path):
    """'mm/(N m)', not 'mm/(n m)' (str.capitalize lowers the rest), and the unit once."""
    from identification.report.page import _estimates

    titles = [g["title"] for g in _estimates(_many_units(read_calibration(messy_dir)))]
    assert "Other (mm/(N m))" in titles and "Other (rad/N)" in titles, titles


def test_an_expected_error_that_is_not_determined_is_a_dash_not_nan(messy_dir, monkeypatch):
    """A generalized model with plane touches keeps terms the planes cannot see (variance inf):
    the ISO 9283 'AP after' at P1..P5 came out NaN and the page printed 'nan'; it prints '-'
    (not determined), as the accuracy section does."""
    import dataclasses

    from identification import iso9283
    from identification.report.page import _iso9283

    record = read_calibration(messy_dir)
    cube, poses = iso9283.predicted_iso9283(record)
    undetermined = tuple(dataclasses.replace(p, ap_after_mm=float("nan")) for p in poses)
    monkeypatch.setattr(iso9283, "predicted_iso9283", lambda r: (cube, undetermined))
    assert [row[-1].text for row in _iso9283(record)["table"].rows] == ["-"] * 5


def test_the_bands_legend_says_how_many_rows_each_bin_holds(messy_dir, monkeypatch, tmp_path):
    """81 rows in 7 bins are bins of 11 and 12 rows: the legend says '11-12', not '11' (it
    said len // bins, short for a count the bins do not divide); in 9 bins, 9 rows each."""
    from identification.report import figures

    monkeypatch.setattr(figures, "PER_POSE_BARS", 10)
    monkeypatch.setattr(figures, "PER_POSE_BINS", 7)
    record = read_calibration(messy_dir)
    assert len(record.poses.outlier) == 81
    for ax in _per_pose_axes(record, monkeypatch, tmp_path):
        (band,) = [m for m in ax.marks if m.kind == "band"]
        assert band.label == "min to max per 11-12 rows", band.label
    monkeypatch.setattr(figures, "PER_POSE_BINS", 9)
    for ax in _per_pose_axes(record, monkeypatch, tmp_path):
        assert [m for m in ax.marks if m.kind == "band"][0].label == "min to max per 9 rows"


@pytest.mark.parametrize("value", ["1e300", "-1e300", "2e7"])
def test_a_pose_table_position_beyond_any_position_is_refused_naming_line_and_column(demo_dir, tmp_path,
                                                                                    value):
    """poses.csv edited to 1e300 mm (report --accept-modified): the distances overflowed to inf
    and the histogram's range failed (an internal error); refused like the data's own reader
    (data.MAX_POSITION_MM), naming the line and column, and no report is written."""
    cal = tmp_path / "cal"
    shutil.copytree(demo_dir, cal)
    shutil.rmtree(cal / "report", ignore_errors=True)
    lines = (cal / "poses.csv").read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[2].split(",")
    cells[header.index("calibrated_x_mm")] = value
    lines[2] = ",".join(cells)
    (cal / "poses.csv").write_text("\n".join(lines) + "\n")
    code, _, err = run("report", cal, "--accept-modified")
    refusal = [line for line in err.splitlines() if ": error:" in line]
    assert code == 2 and len(refusal) == 1, err
    assert "poses.csv: line 3, column calibrated_x_mm" in refusal[0], err
    assert not (cal / "report").exists()
