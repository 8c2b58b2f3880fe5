"""A calibration report for people: one HTML page and its SVG figures, from a calibration
record (in memory, or the report.json and poses.csv of a calibration directory).

    page = write_report("out")                   # out/report/report.html, out/report/*.svg
    page = write_report(record, "my-report")     # a CalibrationRecord: only my-report/ is written

The page shows the position errors before (nominal model, best-fit registered) and after
calibration, per pose and as histograms; the estimates with +-2 std error bars (mm and
mrad); which parameters were kept, which were eliminated, by which rule and into what;
the observability of the pose set (singular values of the column-scaled identification
Jacobian, indices O1..O5); outliers, warnings, fixed parameters; and the 3D scene
(``DIR/scene.html`` if ``ta40-calib view DIR --no-serve`` has written one).

Five modules: :mod:`.figures` (the charts, as SVG text from :mod:`.svg`: numpy only),
:mod:`.page` (the Jinja2 template ``templates/report.html.j2``, escaping every value),
:mod:`.trend` (a robot's calibrations from a history database, read-only) and
:mod:`.writer` (the directory, whole or not at all: :func:`identification.outputs.atomic_output_dir`).
The page has no external CSS, JS or network access: it needs only the SVG files beside it
(and its copy of the scene: a hard link where the file system has them, so a large scene
is on disk once). Given a history database (:mod:`.trend`, ``report DIR --history DB``),
the page adds the robot's calibrations over time and the drift between consecutive ones.
"""

from __future__ import annotations

from .figures import FIGURES, HISTORY_FIGURE
from .page import SCENE
from .trend import HistoryTrend, history_trend
from .writer import PAGE, REPORT_DIR, ReportExistsError, write_report

__all__ = ["FIGURES", "HISTORY_FIGURE", "PAGE", "REPORT_DIR", "SCENE", "HistoryTrend", "ReportExistsError",
           "history_trend", "write_report"]
