"""Writing a report: the page and its figures into one directory, whole or not at all."""

from __future__ import annotations

import logging
import os
import shutil
from pathlib import Path

from ta40_pin.errors import CalibrationError, ParameterError

from ..outputs import OutputExistsError, atomic_output_dir
from ..record import CalibrationRecord, as_record
from ..spelling import pass_option
from ..workflow import Calibration
from .figures import FIGURES, HISTORY_FIGURE, PLOTS, plot_history
from .page import SCENE, render_page
from .trend import HistoryTrend

__all__ = ["PAGE", "REPORT_DIR", "ReportExistsError", "write_report"]

log = logging.getLogger(__name__)

REPORT_DIR = "report"
"""A calibration directory's report, ``DIR/report``."""
PAGE = "report.html"


class ReportExistsError(OutputExistsError):
    def __init__(self, path: Path):
        self.path = path
        CalibrationError.__init__(self, f"{path} already exists: {pass_option('force')} to replace it")


def _link_or_copy(source: Path, target: Path) -> None:
    """A hard link (the scene, which can be large, is then on disk once), else a copy."""
    try:
        os.link(source, target)
    except OSError:
        shutil.copyfile(source, target)


def write_report(
    calibration: CalibrationRecord | Calibration | str | Path,
    out_dir: str | Path | None = None,
    *,
    force: bool = False,
    scene: str | Path | None = None,
    history: HistoryTrend | None = None,
) -> Path:
    """Write the report of ``calibration`` (report.html and its SVG figures); return the page's path.

    ``calibration`` is a calibration directory (written by ``calibrate``: the report goes
    to ``DIR/report`` and embeds ``DIR/scene.html`` if there is one) or a calibration in
    memory, a :class:`~identification.record.CalibrationRecord` or a
    :class:`~identification.workflow.Calibration` (``out_dir`` is then needed, and nothing
    else is written). ``scene`` is a scene file to embed
    (:func:`identification.scene.write_scene_html`); ``history`` the robot's calibrations
    over time (:func:`identification.report.trend.history_trend`: a section and its figure
    :data:`~identification.report.figures.HISTORY_FIGURE`). An existing report directory is
    refused unless ``force``; on any error nothing is left behind (and a replaced report
    stays as it was).
    """
    calibration_dir = Path(calibration) if isinstance(calibration, (str, Path)) else None
    if out_dir is None:
        if calibration_dir is None:
            raise ParameterError("a calibration in memory has no directory: give out_dir, where the "
                                 "report goes")
        out_dir = calibration_dir / REPORT_DIR
    out = Path(out_dir)
    if out.exists() and not force:
        raise ReportExistsError(out)
    record = as_record(calibration)
    if scene is None and calibration_dir is not None and (calibration_dir / SCENE).is_file():
        scene = calibration_dir / SCENE
    with atomic_output_dir(out, force=True) as tmp:
        for key, plot in PLOTS.items():
            log.info("report: figure %s", FIGURES[key])
            plot(record, tmp / FIGURES[key])
        if history is not None:
            plot_history(history, tmp / HISTORY_FIGURE)
        if scene is not None:
            _link_or_copy(Path(scene), tmp / SCENE)
        page = render_page(record, None if scene is None else Path(scene), calibration_dir, history)
        (tmp / PAGE).write_text(page, encoding="utf-8")
    return out / PAGE
