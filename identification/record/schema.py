"""report.json: its names and version, its JSON sections, and its parse with the migrations.

Every key, its unit and what each schema version changed: docs/report-json.md.
:func:`parse_report` checks every key: JSON that is truncated or unreadable, ``{}``, ``[]``
or ``null``, a missing key, a value of the wrong type, another schema or a version it does
not read is a :class:`RecordFileError` naming the file and the key. Versions 2 to 5 are
read into the values of version 6 (:data:`READ_VERSIONS`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import CalibrationError

from ..calibrated_model import MODEL_JSON
from ..data import MAX_POSITION_MM
from ..determinability import Undetermined
from ..integrity import REPORT_INTACT, check_rotation, file_hash
from ..pose_table import POSES_FILE, PoseTable
from ..redundancy import Elimination
from ..workflow import Outlier
from .values import (
    CandidateRecord,
    DataRecord,
    Estimate,
    InitialRecord,
    MeasurementRecord,
    ModelRecord,
    Observability,
    OutlierRejection,
    RegistrationRecord,
    ResidualStatistics,
    RobotRecord,
)

if TYPE_CHECKING:
    from collections.abc import Iterable, Mapping

__all__ = [
    "CALIBRATED_URDF",
    "NOMINAL_URDF",
    "POSES_DESCRIPTION",
    "READ_VERSIONS",
    "REPORT_JSON",
    "SCHEMA",
    "SCHEMA_VERSION",
    "SIDE_FILES",
    "SIGMA_UNITS",
    "RecordFileError",
    "ReportContent",
    "check_poses",
    "eliminated_json",
    "estimates_json",
    "model_record_json",
    "outlier_json",
    "parse_report",
    "rejection_json",
    "report_hash",
]

SCHEMA = "ta40-calib/calibration"
SCHEMA_VERSION = 6
"""Version 2 is the first with a schema; 3 adds ``instrument_estimates``, 4 the error ``model``,
5 ``sigma`` with ``sigma_unit``, ``measurement.reference``, the selection's ``unit`` and
``initial_estimate``, 6 the ``files`` hashes (docs/report-json.md, "Versions")."""
READ_VERSIONS = (2, 3, 4, 5, 6)
SIGMA_UNITS = ("mm", "px")
REPORT_JSON = "report.json"
CALIBRATED_URDF = "calibrated.urdf"
NOMINAL_URDF = "nominal.urdf"
SIDE_FILES = (CALIBRATED_URDF, NOMINAL_URDF, POSES_FILE, MODEL_JSON)
"""The files beside report.json whose hashes it records (version 6)."""

POSES_DESCRIPTION = (
    "one line per data row: its row (1-based) and file line, the joints (rad), the measured, "
    "calibrated and registered nominal positions (mm, instrument frame) and 1 for an outlier left "
    "out of the fit; residual = measured - calibrated"
)
_REWRITE = "re-run ta40-calib calibrate to write a complete report.json"


class RecordFileError(CalibrationError):
    """A report.json that cannot be read as a calibration record: the file, the key (or
    line) to blame, what is wrong, and what to do."""

    def __init__(self, path: str | Path, reason: str, key: str | None = None, fix: str = _REWRITE,
                 line: int | None = None):
        self.path, self.reason, self.key, self.line = Path(path), reason, key, line
        where = f"{path}, line {line}: " if line is not None else f"{path}: "
        super().__init__(f"{where}{'' if key is None else f'key {key!r} '}{reason}; {fix}")


# --------------------------------------------------------------------------- writing


def outlier_json(o: Outlier) -> dict[str, Any]:
    return {"row": o.row, "line": o.line, "distance_mm": o.distance_mm}


def rejection_json(rejection: OutlierRejection) -> dict[str, Any]:
    """report.json's ``outlier_rejection``."""
    return {
        "enabled": rejection.enabled,
        "sigma_hat_mm": rejection.sigma_hat_mm,
        "threshold_mm": rejection.threshold_mm,
        "factor": rejection.factor,
        "rule": rejection.rule,
        "decision": rejection.decision,
        "candidates_kept": [outlier_json(o) for o in rejection.candidates_kept],
    }


def eliminated_json(eliminated: Iterable[Elimination]) -> list[dict[str, Any]]:
    """report.json's ``eliminated``."""
    return [{"parameter": e.parameter, "rule": e.rule,
             "absorbed_by": [{"parameter": n, "coefficient": c} for n, c in e.absorbed_by]}
            for e in eliminated]


def estimates_json(estimates: Iterable[Estimate]) -> dict[str, Any]:
    """report.json's ``estimates`` or ``instrument_estimates``: name -> {value, std, unit}."""
    return {e.name: {"value": e.value, "std": e.std, "unit": e.unit} for e in estimates}


def model_record_json(model: ModelRecord) -> dict[str, Any]:
    """report.json's ``model``: the error model fitted and, for ``auto``, its selection."""
    return {
        "name": model.name,
        "requested": model.requested,
        "terms": [dict(t) for t in model.terms],
        "selection": None if not model.candidates else {
            "folds": model.folds, "seed": model.seed, "rule": model.rule,
            "reason": model.reason, "unit": model.unit,
            "candidates": [{"name": c.name, "n_parameters": c.n_parameters, "cv_rms": c.cv_rms,
                            "cv_se": c.cv_se, "fold_rms": list(c.fold_rms),
                            "skipped": c.skipped} for c in model.candidates],
        },
    }


def report_hash(root: Mapping[str, Any]) -> str:
    """The hash of report.json's content but its own entry in ``files``: its JSON, keys sorted, compact."""
    files = {k: v for k, v in root["files"].items() if k != REPORT_JSON}
    return file_hash(json.dumps({**root, "files": files}, sort_keys=True, separators=(",", ":")))


# --------------------------------------------------------------------------- reading


class _Fields:
    """Typed access to a parsed report.json; every failure names the file and the key."""

    def __init__(self, path: str | Path, root: Any):
        self.path, self.root = path, root

    def fail(self, key: str, reason: str) -> RecordFileError:
        return RecordFileError(self.path, reason, key)

    def get(self, key: str, node: Any = None, prefix: str = "") -> Any:
        node = self.root if node is None else node
        for part in key.split("."):
            if not isinstance(node, dict) or part not in node:
                raise self.fail(prefix + key, "is missing")
            node = node[part]
        return node

    def number(self, key: str, node: Any = None, prefix: str = "", bound: float = np.inf) -> float:
        """A number; beyond +-``bound`` (a stated range) refused."""
        value = self.get(key, node, prefix)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(prefix + key, f"must be a number, not {value!r}")
        if abs(value) > bound:
            raise self.fail(prefix + key, f"is {value:.4g}, beyond +-{bound:.6g}: no calibration has it")
        return float(value)

    def optional_number(self, key: str, node: Any = None, prefix: str = "") -> float | None:
        """A number, or None where report.json holds null (say, outlier rejection off)."""
        return None if self.get(key, node, prefix) is None else self.number(key, node, prefix)

    def integer(self, key: str, node: Any = None, prefix: str = "") -> int:
        value = self.get(key, node, prefix)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(prefix + key, f"must be an integer, not {value!r}")
        return value

    def text(self, key: str, node: Any = None, prefix: str = "") -> str:
        value = self.get(key, node, prefix)
        if not isinstance(value, str):
            raise self.fail(prefix + key, f"must be a string, not {value!r}")
        return value

    def flag(self, key: str, node: Any = None, prefix: str = "") -> bool:
        value = self.get(key, node, prefix)
        if not isinstance(value, bool):
            raise self.fail(prefix + key, f"must be true or false, not {value!r}")
        return value

    def items(self, key: str, node: Any = None, prefix: str = "") -> list:
        value = self.get(key, node, prefix)
        if not isinstance(value, list):
            raise self.fail(prefix + key, "must be a list")
        return value

    def mapping(self, key: str, what: str) -> dict:
        value = self.get(key)
        if not isinstance(value, dict):
            raise self.fail(key, f"must be an object: {what}")
        return value

    def texts(self, key: str) -> tuple[str, ...]:
        values = self.items(key)
        if not all(isinstance(v, str) for v in values):
            raise self.fail(key, "must be a list of strings")
        return tuple(values)

    def array(self, key: str, shape: tuple[int | None, ...], bound: float = np.inf) -> NDArray[np.float64]:
        try:
            values: NDArray[np.float64] = np.asarray(self.get(key), dtype=float)
        except (TypeError, ValueError) as err:
            raise self.fail(key, "must be an array of numbers") from err
        if values.ndim != len(shape) or any(n is not None and n != m for n, m in zip(shape, values.shape)):
            want = "(" + ", ".join("N" if n is None else str(n) for n in shape) + ")"
            raise self.fail(key, f"must have shape {want}, got {values.shape}")
        if not np.isfinite(values).all():
            raise self.fail(key, "holds a NaN or infinite value")
        if (np.abs(values) > bound).any():
            raise self.fail(key, f"holds {values[np.abs(values) > bound][0]:.4g}, beyond +-{bound:.6g}: no "
                            "calibration has it")
        return values

    def outliers(self, key: str, node: Any = None, prefix: str = "") -> tuple[Outlier, ...]:
        found = []
        for i, o in enumerate(self.items(key, node, prefix)):
            at = f"{prefix}{key}[{i}]."
            found.append(Outlier(self.integer("row", o, at), self.integer("line", o, at),
                                 self.number("distance_mm", o, at)))
        return tuple(found)



@dataclass(frozen=True)
class ReportContent:
    """report.json parsed: the record's fields but the side files, and where they are."""

    fields: dict[str, Any]
    poses_file: str
    poses_rows: int
    poses_columns: tuple[str, ...]
    path: str | Path
    files: dict[str, str] | None = None
    """The hashes of the files beside report.json, and for report.json :data:`REPORT_INTACT`
    or not (version 6; None before)."""

    @property
    def robot(self) -> RobotRecord:
        return self.fields["robot"]


def parse_report(text: str, path: str | Path) -> ReportContent:
    """report.json's text as the record's values, every key checked (docs/report-json.md), in
    the order of the file: the first key that is wrong is the one named."""
    f = _Fields(path, _json_object(text, path))
    version = _version(f)
    fields: dict[str, Any] = dict(
        robot=RobotRecord(f.text("robot.urdf"), f.text("robot.tool_frame"), f.texts("robot.joints")),
        data=DataRecord(f.text("data.file"), f.integer("data.n_rows")),
        measurement=_parse_measurement(f, version),
        outlier_rejection=_parse_rejection(f),
        **_parse_parameters(f, version),
    )
    indices = f.mapping("observability.indices", "name -> number")
    definitions = f.mapping("observability.definitions", "name -> text")
    poses_file = f.text("poses.file")
    if Path(poses_file).name != poses_file:
        raise f.fail("poses.file", f"must name a file beside report.json, not {poses_file!r}")
    rotation = f.array("registration.rotation", (3, 3), 1.0 + 1e-6)
    check_rotation(rotation, path, "registration.rotation")
    fields.update(
        n_poses=f.integer("n_poses"),
        outliers=f.outliers("outliers"),
        warnings=f.texts("warnings"),
        identifiable=f.texts("identifiable_parameters"),
        registration=RegistrationRecord(tuple(map(tuple, rotation.tolist())),
                                        tuple(f.array("registration.translation_mm", (3,),
                                                      MAX_POSITION_MM).tolist())),
        residuals=ResidualStatistics(f.number("rms_residual_mm"), f.number("max_residual_mm")),
        **_sigma(f, version, fields["measurement"].kind),
        nominal_registered=ResidualStatistics(f.number("nominal_registered_rms_mm"),
                                              f.number("nominal_registered_max_mm")),
        condition_number=f.number("condition_number"),
        iterations=f.integer("iterations"),
        converged=f.flag("converged"),
        solver_message=f.text("solver_message"),
        observability=_parse_observability(f, indices, definitions),
    )
    fields["model"] = _parse_model(f, version) if version >= 4 else ModelRecord()
    fields["initial"] = _parse_initial(f) if version >= 5 else InitialRecord()
    files = _parse_files(f) if version >= 6 else None
    return ReportContent(fields, poses_file, f.integer("poses.n_rows"), f.texts("poses.columns"), path, files)


def _json_object(text: str, path: str | Path) -> dict[str, Any]:
    """report.json's text as its JSON object."""
    try:
        root = json.loads(text)
    except json.JSONDecodeError as err:
        raise RecordFileError(path, f"not valid JSON ({err.msg})", line=err.lineno) from err
    if not isinstance(root, dict):
        raise RecordFileError(path, "must hold a JSON object, the calibration record")
    return root


def _version(f: _Fields) -> int:
    """The schema version of a calibration record, one of :data:`READ_VERSIONS`."""
    if "schema" not in f.root:
        raise f.fail("schema", "is missing: not a calibration record, or one written before schema "
                     f"version {SCHEMA_VERSION}")
    if f.text("schema") != SCHEMA:
        raise f.fail("schema", f"is {f.root['schema']!r}, not {SCHEMA!r}: not a calibration record")
    version = f.integer("schema_version")
    if version not in READ_VERSIONS:
        raise RecordFileError(f.path, f"is {version}, and this ta40-calib reads schema version "
                              f"{', '.join(map(str, READ_VERSIONS))} only", "schema_version",
                              fix="read it with the ta40-calib that wrote it, or re-run ta40-calib calibrate")
    return version


def _parse_measurement(f: _Fields, version: int) -> MeasurementRecord:
    """report.json's ``measurement`` (``reference`` from version 5; {} before)."""
    noise = f.mapping("measurement.noise", "name -> number")
    reference = f.mapping("measurement.reference", "name -> value") if version >= 5 else {}
    return MeasurementRecord(f.text("measurement.kind"),
                             {name: f.number(name, noise, "measurement.noise.") for name in noise},
                             reference)


def _parse_rejection(f: _Fields) -> OutlierRejection:
    """report.json's ``outlier_rejection``."""
    rejection = f.get("outlier_rejection")
    at = "outlier_rejection."
    return OutlierRejection(
        enabled=f.flag("enabled", rejection, at),
        sigma_hat_mm=f.optional_number("sigma_hat_mm", rejection, at),
        threshold_mm=f.optional_number("threshold_mm", rejection, at),
        factor=f.optional_number("factor", rejection, at),
        rule=f.text("rule", rejection, at),
        decision=f.text("decision", rejection, at),
        candidates_kept=f.outliers("candidates_kept", rejection, at),
    )


def _parse_parameters(f: _Fields, version: int) -> dict[str, Any]:
    """The record's ``undetermined``, ``eliminated``, ``estimates`` and ``instrument`` (report.json's
    ``instrument_estimates``, from version 3; none before)."""
    undetermined = tuple(
        Undetermined(f.text("parameter", u, f"undetermined[{i}]."), f.text("cause", u, f"undetermined[{i}]."),
                     f.text("reason", u, f"undetermined[{i}]."))
        for i, u in enumerate(f.items("undetermined"))
    )
    if f.texts("fixed_parameters") != tuple(u.parameter for u in undetermined):
        raise f.fail("fixed_parameters", "must name the parameters of 'undetermined', in its order")
    eliminated = []
    for i, entry in enumerate(f.items("eliminated")):
        at = f"eliminated[{i}]."
        terms = tuple(
            (f.text("parameter", term, f"{at}absorbed_by[{j}]."),
             f.number("coefficient", term, f"{at}absorbed_by[{j}]."))
            for j, term in enumerate(f.items("absorbed_by", entry, at))
        )
        eliminated.append(Elimination(f.text("parameter", entry, at), f.text("rule", entry, at), terms))
    return {"undetermined": undetermined, "eliminated": tuple(eliminated),
            "estimates": _parse_estimates(f, "estimates"),
            "instrument": _parse_estimates(f, "instrument_estimates") if version >= 3 else ()}


def _parse_estimates(f: _Fields, key: str) -> tuple[Estimate, ...]:
    """report.json's ``estimates`` or ``instrument_estimates``: name -> {value, std, unit}."""
    node = f.mapping(key, "name -> {value, std, unit}")
    return tuple(
        Estimate(name, f.number("value", e, f"{key}.{name}.", MAX_POSITION_MM),
                 f.number("std", e, f"{key}.{name}."),
                 f.text("unit", e, f"{key}.{name}."))
        for name, e in node.items()
    )


def _parse_observability(f: _Fields, indices: dict[str, Any], definitions: dict[str, Any]) -> Observability:
    """report.json's ``observability``, its ``indices`` and ``definitions`` objects given."""
    return Observability(
        tuple(f.array("observability.singular_values", (None,)).tolist()),
        {name: f.number(name, indices, "observability.indices.") for name in indices},
        {name: f.text(name, definitions, "observability.definitions.") for name in definitions},
    )


def _parse_files(f: _Fields) -> dict[str, str]:
    """report.json's ``files``: name -> hash of each file beside it, and for report.json
    itself whether its content still has the hash it was written with."""
    files = f.mapping("files", "name -> sha256:<hex>")
    if not all(isinstance(v, str) for v in files.values()) or not set(files) <= {*SIDE_FILES, REPORT_JSON}:
        raise f.fail("files", f"must map some of {', '.join((*SIDE_FILES, REPORT_JSON))} to their hashes")
    if REPORT_JSON in files:
        intact = files[REPORT_JSON] == report_hash(f.root)
        files = {**files, REPORT_JSON: REPORT_INTACT if intact else "edited"}
    return files


def _parse_initial(f: _Fields) -> InitialRecord:
    """report.json's ``initial_estimate``, every key checked."""
    kind = f.text("initial_estimate.kind")
    if kind == "nominal":
        return InitialRecord()
    if kind != "axes":
        raise f.fail("initial_estimate.kind", f"must be nominal or axes, not {kind!r}")
    return InitialRecord(kind, f.text("initial_estimate.circles"), f.texts("initial_estimate.joints"),
                         f.texts("initial_estimate.without_circle"),
                         f.number("initial_estimate.circle_rms_mm"), f.number("initial_estimate.data_rms_mm"),
                         f.number("initial_estimate.nominal_rms_mm"))


def _sigma(f: _Fields, version: int, kind: str) -> dict[str, Any]:
    """The record's ``sigma`` and ``sigma_unit``: version 5's keys, checked against its
    ``sigma_mm``; before it only ``sigma_mm``, which held px for a camera."""
    if version < 5:
        return {"sigma": f.number("sigma_mm", bound=MAX_POSITION_MM),
                "sigma_unit": "px" if kind == "camera" else "mm"}
    sigma, unit = f.number("sigma", bound=MAX_POSITION_MM), f.text("sigma_unit")
    if unit not in SIGMA_UNITS:
        raise f.fail("sigma_unit", f"is {unit!r}, not one of {', '.join(SIGMA_UNITS)}")
    sigma_mm = f.optional_number("sigma_mm")
    if sigma_mm != (sigma if unit == "mm" else None):
        raise f.fail("sigma_mm", f"must be sigma when sigma_unit is mm and null otherwise, not {sigma_mm!r}")
    return {"sigma": sigma, "sigma_unit": unit}


def _parse_model(f: _Fields, version: int) -> ModelRecord:
    """report.json's ``model``, every key checked (version 4: the CV keys in mm)."""
    terms = f.items("model.terms")
    if not all(isinstance(t, dict) for t in terms):
        raise f.fail("model.terms", "must be a list of objects")
    selection = f.get("model.selection")
    name, requested = f.text("model.name"), f.text("model.requested")
    if selection is None:
        return ModelRecord(name, requested, tuple(terms))
    at = "model.selection."
    suffix = "_mm" if version < 5 else ""
    unit = "mm" if version < 5 else f.text("unit", selection, at)
    if unit not in SIGMA_UNITS:
        raise f.fail(at + "unit", f"must be one of {', '.join(SIGMA_UNITS)}, not {unit!r}")
    candidates = []
    for i, c in enumerate(f.items("candidates", selection, at)):
        where = f"{at}candidates[{i}]."
        folds = f.items("fold_rms" + suffix, c, where)
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in folds):
            raise f.fail(where + "fold_rms" + suffix, "must be a list of numbers")
        candidates.append(CandidateRecord(
            f.text("name", c, where), f.integer("n_parameters", c, where),
            f.optional_number("cv_rms" + suffix, c, where), f.optional_number("cv_se" + suffix, c, where),
            tuple(float(v) for v in folds), f.text("skipped", c, where)))
    if name not in {c.name for c in candidates}:
        raise f.fail("model.name", f"is {name!r}, not one of the candidates of model.selection")
    return ModelRecord(name, requested, tuple(terms), tuple(candidates), f.integer("folds", selection, at),
                       f.integer("seed", selection, at), f.text("reason", selection, at), unit)


def check_poses(content: ReportContent, poses: PoseTable, path: str | Path) -> None:
    """The per-pose table is the one report.json describes."""
    name, n_rows = content.poses_file, content.fields["data"].n_rows
    flagged = {int(i) + 1 for i in np.flatnonzero(poses.outlier)}
    problems = [
        ("data.n_rows", n_rows == len(poses), f"is {n_rows}, but {name} holds {len(poses)} rows"),
        ("poses.n_rows", content.poses_rows == len(poses),
         f"is {content.poses_rows}, but {name} holds {len(poses)} rows"),
        ("robot.joints", poses.n_joints == len(content.robot.joints),
         f"names {len(content.robot.joints)} joints, but {name} has {poses.n_joints}"),
        ("poses.columns", list(content.poses_columns) == poses.columns,
         f"must be the header of {name}, {','.join(poses.columns)}"),
        ("outliers", flagged == {o.row for o in content.fields["outliers"]},
         f"does not list the rows {name} flags as outliers"),
    ]
    for key, ok, reason in problems:
        if not ok:
            raise RecordFileError(path, reason, key)
