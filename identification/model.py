"""The complete calibrated model, for using a calibration: ``model.json`` and :class:`CalibratedModel`.

A URDF carries the geometric errors only, so ``calibrate`` writes the complete model
beside ``calibrated.urdf``: ``model.json`` holds the model's name, its joint terms (the
resolved masses and payload of a compliance, the order of the harmonics), every
parameter with its unit, the covariance of the identified ones, the instrument's
registration and the noise level. With ``nominal.urdf`` beside it, that is everything a
prediction needs::

    model = CalibratedModel.load("out")                 # out/model.json, out/nominal.urdf
    p_mm = model.positions_mm(q_rad, payload_kg)       # (N, 3) mm, instrument frame
    std_mm = model.position_std_mm(q_rad, payload_kg)  # (N,) 1-sigma position uncertainty
    dq = model.joint_corrections(q_rad, payload_kg)    # (N, n): the arm sits at q + dq

Units: joints in rad (m for a prismatic joint), positions in mm in the instrument frame
(the tracker's), payload in kg. ``model.json``, schema ``"ta40-calib/model"`` version 2
(version 1, without ``sigma`` and ``sigma_unit``, is read too: its ``sigma_mm`` as mm)::

    schema, schema_version
    model                  geometric | compliance | harmonic1 | harmonic | full
    robot                  {urdf: "nominal.urdf", tool_frame, joints}
    terms                  [{kind: "compliance", masses, lumped_masses_kg, payload: {mass_kg, com_m}}
                            | {kind: "harmonics", order}]
    parameters             [{name, value, unit}]: all of them, in the model's layout order
                           (eliminated ones 0)
    identified             [name]: the fitted ones, the covariance's order
    covariance             identified x identified, in their units (null: not determined)
    registration           {rotation (3x3), translation_mm}: instrument <- robot base
    sigma, sigma_unit      the fit's noise per coordinate and its unit: "mm" (positions), "px"
                           (a camera)
    sigma_mm               sigma when it is in mm, else null
    targets                for reflectors and a camera's targets: {names, offsets_mm (k x 3, in
                           the tool frame), covariance ((p + 3k) x (p + 3k): the identified
                           parameters, then the offsets)}; null for a point, a pose, planes
                           (version 3)

With targets, :meth:`CalibratedModel.target_positions_mm` and ``target_std_mm`` predict
where each one is (``ta40-calib predict`` writes them instead of the tool point).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import CalibrationError, InputShapeError, NonFiniteError

from .error_model import ErrorModel
from .models.nongeometric import NonGeometricModel, terms_from_json, terms_to_json

if TYPE_CHECKING:
    from collections.abc import Callable

    from ta40_pin.robot import Robot

    from .estimation import CalibrationResult
    from .record import CalibrationRecord

__all__ = ["MODEL_JSON", "MODEL_SCHEMA", "CalibratedModel", "ModelFileError", "model_json", "record_model"]

Array = NDArray[np.float64]

MODEL_JSON = "model.json"
MODEL_SCHEMA = "ta40-calib/model"
MODEL_SCHEMA_VERSION = 3
MODEL_READ_VERSIONS = (1, 2, 3)


class ModelFileError(CalibrationError):
    """A model.json that cannot be used: the file, the key, what is wrong."""

    def __init__(self, path: str | Path, reason: str, key: str | None = None):
        self.path, self.key, self.reason = Path(path), key, reason
        super().__init__(f"{path}: {'' if key is None else f'key {key!r} '}{reason}; re-run ta40-calib "
                         "calibrate to write it")


def model_json(result: CalibrationResult, model_name: str) -> str:
    """The text of model.json for a fit (module docstring)."""
    em = result.error_model
    terms = em.resolved_terms if isinstance(em, NonGeometricModel) else ()
    content = {
        "schema": MODEL_SCHEMA,
        "schema_version": MODEL_SCHEMA_VERSION,
        "model": model_name,
        "robot": {"urdf": "nominal.urdf", "tool_frame": em.robot.tool_frame, "joints": em.joint_names},
        "terms": terms_to_json(terms),
        "parameters": [{"name": p.name, "value": float(v), "unit": p.unit}
                       for p, v in zip(em.layout, result.x)],
        "identified": list(result.identifiable.names),
        "covariance": [[float(c) if np.isfinite(c) else None for c in row] for row in result.covariance],
        "registration": {"rotation": result.registration.rotation.tolist(),
                         "translation_mm": result.registration.translation_mm.tolist()},
        "sigma": result.sigma_mm,
        "sigma_unit": result.measurement.sigma_unit,
        "sigma_mm": result.sigma_mm if result.measurement.sigma_unit == "mm" else None,
        "targets": _targets_json(result),
    }
    return json.dumps(content, indent=1) + "\n"


def _target_names(result: CalibrationResult) -> list[str]:
    """The reflectors' or camera targets' names, in the instrument layout's order (their
    offsets come first there)."""
    names = []
    for p in result.measurement.instrument_layout:
        if p.kind == "offset" and p.frame not in names:
            names.append(p.frame)
    return names


def _targets_json(result: CalibrationResult) -> dict[str, Any] | None:
    names = _target_names(result)
    if not names or result.joint_covariance is None:
        return None
    k3, p = 3 * len(names), len(result.identifiable.indices)
    kept = list(range(p)) + [p + i for i in range(k3)]
    covariance = result.joint_covariance[np.ix_(kept, kept)]
    return {"names": names, "offsets_mm": result.instrument[:k3].reshape(-1, 3).tolist(),
            "covariance": [[float(c) if np.isfinite(c) else None for c in row] for row in covariance]}


@dataclass(frozen=True, eq=False)
class CalibratedModel:
    """A calibrated arm, geometric errors and joint terms: predictions in the instrument frame."""

    error_model: ErrorModel
    """The model (a :class:`~identification.models.NonGeometricModel` beyond geometric)."""
    name: str
    x: Array
    """Every parameter, in the model's layout (mm, rad, rad/Nm)."""
    identified: tuple[int, ...]
    """Indices of the fitted parameters: the covariance's order."""
    covariance: Array
    rotation: Array
    """Instrument <- base: p_instrument = rotation @ p_base + translation_mm."""
    translation_mm: Array
    sigma: float
    """The fit's noise per coordinate, in ``sigma_unit``."""
    sigma_unit: str = "mm"
    """"mm", or "px" for a camera."""
    target_names: tuple[str, ...] = ()
    """Reflectors or camera targets on the tool (``reflector1``..., ``target1``...), if any."""
    target_offsets_mm: Array = field(default_factory=lambda: np.zeros((0, 3)))
    """(k, 3) their offsets in the tool frame."""
    target_covariance: Array | None = None
    """Of (the identified parameters, the offsets), for the targets' uncertainty."""

    @property
    def sigma_mm(self) -> float | None:
        """The fit's noise in mm; None when it is not a length (a camera's, in px)."""
        return self.sigma if self.sigma_unit == "mm" else None

    @classmethod
    def load(cls, directory: str | Path) -> CalibratedModel:
        """The model in a directory written by ``calibrate`` (model.json, nominal.urdf)."""
        from .workflow import load_robot

        directory = Path(directory)
        path = directory / MODEL_JSON
        try:
            content = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError as err:
            raise ModelFileError(path, "not found (written by calibrate beside calibrated.urdf)") from err
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise ModelFileError(path, f"cannot be read ({err.__class__.__name__}: {err})") from err
        return cls.from_json(content, lambda urdf, tool: load_robot(directory / urdf, tool), path)

    @classmethod
    def from_text(cls, text: str, nominal: Robot, source: str | Path = "<model.json>") -> CalibratedModel:
        """The model of a model.json text, on the nominal robot ``nominal`` (a record in memory)."""
        try:
            content = json.loads(text)
        except json.JSONDecodeError as err:
            raise ModelFileError(source, f"is not valid JSON ({err.msg})") from err
        return cls.from_json(content, lambda urdf, tool: nominal, Path(str(source)))

    @classmethod
    def from_json(cls, content: Any, robot_for: Callable[[str, str], Robot], path: Path) -> CalibratedModel:
        """The model of model.json's content; ``robot_for(urdf, tool_frame)`` gives its nominal robot."""
        def get(key: str) -> Any:
            if not isinstance(content, dict) or key not in content:
                raise ModelFileError(path, "is missing", key)
            return content[key]

        version = get("schema_version")
        if get("schema") != MODEL_SCHEMA or version not in MODEL_READ_VERSIONS:
            raise ModelFileError(path, f"must be {MODEL_SCHEMA!r} version "
                                 f"{' or '.join(map(str, MODEL_READ_VERSIONS))}", "schema")
        robot_info = get("robot")
        if not isinstance(robot_info, dict) or not isinstance(robot_info.get("tool_frame"), str):
            raise ModelFileError(path, "must be {urdf, tool_frame, joints}", "robot")
        robot = robot_for(str(robot_info.get("urdf", "nominal.urdf")), robot_info["tool_frame"])
        try:
            terms = terms_from_json(get("terms"), str(path))
        except CalibrationError as err:
            raise ModelFileError(path, str(err), "terms") from err
        em: ErrorModel = NonGeometricModel(robot, terms) if terms else ErrorModel(robot)
        parameters = get("parameters")
        try:
            names = [p["name"] for p in parameters]
            x = np.array([float(p["value"]) for p in parameters])
        except (TypeError, KeyError, ValueError) as err:
            raise ModelFileError(path, "must be a list of {name, value, unit}", "parameters") from err
        if names != list(em.names):
            raise ModelFileError(path, f"must name the {em.n_parameters} parameters of this model in its "
                                 "order", "parameters")
        identified = get("identified")
        if not isinstance(identified, list) or not set(identified) <= set(names):
            raise ModelFileError(path, "must list parameters of 'parameters'", "identified")
        index = tuple(names.index(n) for n in identified)
        arrays = {}
        for key, shape in (("covariance", (len(index), len(index))),):
            try:
                rows = [[np.inf if c is None else c for c in row] for row in get(key)]
                arrays[key] = np.array(rows, float).reshape(shape)
            except (TypeError, ValueError) as err:
                raise ModelFileError(path, f"must be a {shape[0]} x {shape[1]} array", key) from err
        registration = get("registration")
        try:
            rotation = np.array(registration["rotation"], float).reshape(3, 3)
            translation = np.array(registration["translation_mm"], float).reshape(3)
        except (TypeError, KeyError, ValueError) as err:
            raise ModelFileError(path, "must hold rotation (3x3) and translation_mm (3)",
                                 "registration") from err
        sigma_key, unit = ("sigma_mm", "mm") if version == 1 else ("sigma", get("sigma_unit"))
        try:
            sigma = float(get(sigma_key))
        except (TypeError, ValueError) as err:
            raise ModelFileError(path, "must be a number", sigma_key) from err
        if unit not in ("mm", "px"):
            raise ModelFileError(path, f"must be 'mm' or 'px', not {unit!r}", "sigma_unit")
        if not all(np.all(np.isfinite(v)) for v in (x, rotation, translation)):
            raise ModelFileError(path, "holds a value that is not finite", "parameters")
        target_names, offsets, target_covariance = _read_targets(get("targets") if version >= 3 else None,
                                                                 len(index), path)
        return cls(em, str(get("model")), x, index, arrays["covariance"], rotation, translation, sigma,
                   str(unit), target_names, offsets, target_covariance)

    @classmethod
    def from_result(cls, result: CalibrationResult, name: str = "") -> CalibratedModel:
        """The model of a fit held in memory."""
        targets = _targets_json(result)
        names, offsets, covariance = _read_targets(json.loads(json.dumps(targets)),
                                                   len(result.identifiable.indices), Path("<in memory>"))
        return cls(result.error_model, name, result.x, tuple(result.identifiable.indices), result.covariance,
                   result.registration.rotation, result.registration.translation_mm, result.sigma_mm,
                   result.measurement.sigma_unit, names, offsets, covariance)

    @property
    def n_joints(self) -> int:
        return self.error_model.n_joints

    def _inputs(self, q_rad: Any, payload_kg: Any) -> tuple[Array, Array | None]:
        q = np.asarray(q_rad, float)
        if q.ndim != 2 or q.shape[1] != self.n_joints:
            raise InputShapeError("joint angles", f"(N, {self.n_joints})", q.shape)
        if not np.all(np.isfinite(q)):
            raise NonFiniteError("joint angles", tuple(int(i) for i in np.argwhere(~np.isfinite(q))[0]))
        if payload_kg is None:
            return q, None
        payload = np.asarray(payload_kg, float)
        if payload.shape != (len(q),):
            raise InputShapeError("payload_kg", f"({len(q)},)", payload.shape)
        if not np.all(np.isfinite(payload)):
            raise NonFiniteError("payload_kg", (int(np.argmin(np.isfinite(payload))),))
        return q, payload

    def positions_mm(self, q_rad: Any, payload_kg: Any = None) -> Array:
        """Tool positions (N, 3) in mm in the instrument frame at joints ``q_rad`` (N, n), rad;
        ``payload_kg`` (N,), or None for the model's own payload (0 unless calibrated with one)."""
        q, payload = self._inputs(q_rad, payload_kg)
        base = self.error_model.positions_mm(self.x, q, payload_kg=payload)
        return np.asarray(base @ self.rotation.T + self.translation_mm)

    def position_std_mm(self, q_rad: Any, payload_kg: Any = None) -> Array:
        """1-sigma uncertainty (N,) mm of each predicted position, from the parameters'
        covariance (first order): sqrt(trace(J C J^T)) per pose."""
        q, payload = self._inputs(q_rad, payload_kg)
        jac = self.error_model.jacobian(self.x, q, columns=self.identified, payload_kg=payload)
        return np.asarray(np.sqrt(np.einsum("nip,pq,niq->n", jac, self.covariance, jac)))

    def _target_jacobians(self, q_rad: Any, payload_kg: Any) -> tuple[Array, Array, Array]:
        from .measurements.reflectors import ReflectorsMeasurement

        if not self.target_names:
            raise CalibrationError("this calibration has no reflectors or camera targets: its tool point "
                                   "is positions_mm")
        q, payload = self._inputs(q_rad, payload_kg)
        targets = ReflectorsMeasurement(len(self.target_names))
        return targets._jacobians(self.error_model, self.x, self.target_offsets_mm.ravel(), q, self.rotation,
                                  self.identified, payload)

    def target_positions_mm(self, q_rad: Any, payload_kg: Any = None) -> Array:
        """Each reflector's or target's position (N, k, 3) in mm in the instrument frame (for a
        camera: camera 1's optical frame)."""
        points = self._target_jacobians(q_rad, payload_kg)[0]
        return np.asarray(points @ self.rotation.T + self.translation_mm)

    def target_std_mm(self, q_rad: Any, payload_kg: Any = None) -> Array:
        """1-sigma uncertainty (N, k) mm of each predicted target, from the covariance of the
        identified parameters and the offsets (first order)."""
        _, arm, inst = self._target_jacobians(q_rad, payload_kg)
        assert self.target_covariance is not None  # read with the targets
        jac = np.concatenate([arm, inst], axis=2)
        variance = np.einsum("nip,pq,niq->ni", jac, self.target_covariance, jac)
        return np.asarray(np.sqrt(variance.reshape(len(jac), -1, 3).sum(axis=2)))

    def joint_corrections(self, q_rad: Any, payload_kg: Any = None) -> Array:
        """dq (N, n): the arm at commanded joints q sits where the geometric part puts q + dq
        (gravity deflection and transmission errors; zeros for a geometric model)."""
        q, payload = self._inputs(q_rad, payload_kg)
        if not isinstance(self.error_model, NonGeometricModel):
            return np.zeros_like(q)
        return self.error_model.joint_corrections(self.x, q, payload)

    def corrected_joint_offsets(self, q_rad: Any, payload_kg: Any = None) -> Array:
        """The same as :meth:`joint_corrections` (the name joint compensation calls)."""
        return self.joint_corrections(q_rad, payload_kg)


def record_model(record: CalibrationRecord) -> CalibratedModel | None:
    """The complete model of a calibration record: its model.json on its nominal robot; None
    for a record without one (report.json version 2: geometric, calibrated.urdf is all of it)."""
    if not record.model_json:
        return None
    return CalibratedModel.from_text(record.model_json, record.nominal_robot(), record._side_file(MODEL_JSON))


def _read_targets(content: Any, n_identified: int,
                  path: Path) -> tuple[tuple[str, ...], Array, Array | None]:
    """model.json's ``targets``: (names, offsets (k, 3) mm, covariance), or none."""
    if content is None:
        return (), np.zeros((0, 3)), None
    try:
        names = tuple(str(n) for n in content["names"])
        offsets = np.array(content["offsets_mm"], float).reshape(len(names), 3)
        size = n_identified + 3 * len(names)
        covariance = np.array([[np.inf if c is None else c for c in row] for row in content["covariance"]],
                              float).reshape(size, size)
    except (TypeError, KeyError, ValueError) as err:
        raise ModelFileError(path, "must be {names, offsets_mm (k x 3), covariance} or null",
                             "targets") from err
    if not np.all(np.isfinite(offsets)):
        raise ModelFileError(path, "holds a value that is not finite", "targets")
    return names, offsets, covariance
