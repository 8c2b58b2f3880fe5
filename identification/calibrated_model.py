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

Two uncertainties, not to be confused (:mod:`identification.accuracy`):

* ``position_std_mm``: the model's error against the true arm, sqrt(trace(J C J^T)) from the
  covariance C of the identified parameters (every model-error variance goes into
  :meth:`CalibratedModel.position_covariance_mm2`, the one place the others read);
* ``bound_mm(q, P)``: the radius within which a new *measurement* at q falls with
  probability P: that covariance plus the fit's scatter sigma^2 I per coordinate (on a real
  arm mostly model error the terms do not capture), the quantile of |e| for
  e ~ N(0, J C J^T + sigma^2 I) (:mod:`identification.radius`).

Units: joints in rad (m for a prismatic joint), positions in mm in the instrument frame
(the tracker's), payload in kg. ``model.json``, schema ``"ta40-calib/model"`` version 4
(version 1, without ``sigma`` and ``sigma_unit``, is read too: its ``sigma_mm`` as mm;
versions 1-3 have no ``calibrated_range``)::

    schema, schema_version
    model                  geometric | compliance | harmonic1 | harmonic | full | coupled, or one of
                           them with the residual GP: harmonic+gp ...
    robot                  {urdf: "nominal.urdf", tool_frame, joints}
    terms                  [{kind: "compliance", masses, lumped_masses_kg, payload: {mass_kg, com_m}}
                            | {kind: "harmonics", order} | {kind: "couplings", pairs: [[i, j], ...]}]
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
    calibrated_range       {lower, upper}: each joint's min..max over the rows the fit kept,
                           rad (m for a prismatic joint) (version 4;
                           :mod:`identification.workspace`)
    scatter_mm             the fit's position scatter per coordinate, mm (version 4;
                           :func:`position_scatter_mm`); null without measured points
    targets.intrinsics     a board calibration with the camera's intrinsics estimated: {names, values,
                           cross, covariance} (:mod:`identification.estimated_intrinsics`); absent
                           otherwise
    hand_eye               a camera on the tool: {names, values, board_points_mm, covariance}
                           (:mod:`identification.hand_eye_record`); absent otherwise
    residual_gp            for a ``<model>+gp``: the Gaussian process over the physical model's
                           residual (:mod:`identification.terms.residual_gp`), {kernel: "matern52",
                           frame: "base", inputs_rad (N x n), length_scales_rad (n), signal_std_mm,
                           noise_std_mm, alpha_per_mm (N x 3)}; null otherwise (version 4)

With a residual GP, positions add its mean (in the base frame, before the registration)
and ``position_std_mm`` its variance (the three coordinates' latent variance): evaluated
with numpy from these values, no refitting and no scikit-learn.

With targets, :meth:`CalibratedModel.target_positions_mm` and ``target_std_mm`` predict
where each one is (``ta40-calib predict`` writes them instead of the tool point). For a
camera, given its intrinsics (not stored: ``--camera camera_info.yaml``),
:meth:`CalibratedModel.target_pixel_jacobians`, ``target_pixel_covariance_px2`` and
``target_pixel_bound_px`` predict each target's pixel, its error against the true arm's and
the radius (px) a new reading falls within: the camera's accuracy in its own unit (with
intrinsics estimated with the arm, their uncertainty included; for a camera on the tool, each
board point's pixel from the hand-eye transform).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple, cast

import numpy as np
from numpy.typing import NDArray

from ta40_pin._lazy import instance_of_loaded
from ta40_pin.errors import CalibrationError, InputShapeError, NonFiniteError

from .data import MAX_POSITION_MM
from .kinematic_errors import ErrorModel
from .radius import normal_radius_quantile
from .workspace import JointRange, term_joints

if TYPE_CHECKING:
    from collections.abc import Callable

    from ta40_pin.robot import Robot

    from .estimated_intrinsics import EstimatedIntrinsics
    from .estimation import CalibrationResult
    from .hand_eye_record import HandEyeRecord
    from .instruments.board import BoardMeasurement
    from .instruments.camera import CameraIntrinsics
    from .record import CalibrationRecord
    from .terms.residual_gp import ResidualGP

__all__ = ["MODEL_JSON", "MODEL_SCHEMA", "CalibratedModel", "ModelFileError", "TargetPixels", "model_json",
           "position_scatter_mm", "record_model", "terms_json"]

Array = NDArray[np.float64]


class TargetPixels(NamedTuple):
    """Each camera target's predicted pixel at N poses, from one projection
    (:meth:`CalibratedModel.target_pixels`)."""

    pixels: Array
    """(N, k, 2) px."""
    jacobian: Array
    """(N, k, 2, p): d pixel / d (identified parameters, offsets[, intrinsics])."""
    seen: NDArray[np.bool_]
    """(N, k): whether the camera sees the target (:meth:`CalibratedModel.target_in_view`)."""

MODEL_JSON = "model.json"
MODEL_SCHEMA = "ta40-calib/model"
MODEL_SCHEMA_VERSION = 4
MODEL_READ_VERSIONS = (1, 2, 3, 4)


def _check_magnitudes(path: Path, values: dict[str, tuple[NDArray[np.float64], float]],
                      covariance: NDArray[np.float64]) -> None:
    """Refuse a number no calibration has (a hand edit, a 1e308) before any linear algebra:
    each of ``values`` (key: (numbers, bound)) finite and within its bound (parameters and
    the instrument's translation within 10 km in mm, rotation entries within 1), the
    covariance's entries within (10 km)^2 or inf (null: a parameter not determined)."""
    for key, (numbers, bound) in values.items():
        beyond = np.flatnonzero(~(np.abs(numbers.ravel()) <= bound))
        if beyond.size:
            raise ModelFileError(path, f"holds {numbers.ravel()[beyond[0]]:.4g}, beyond +-{bound:.6g}: no "
                                 "calibration has it (a hand edit?)", key)
    huge = np.isfinite(covariance) & (np.abs(covariance) > MAX_POSITION_MM**2)
    bad = covariance[np.isnan(covariance) | huge]
    if bad.size:
        raise ModelFileError(path, f"holds {bad[0]:.4g}, beyond +-{MAX_POSITION_MM**2:g} mm^2 (null for a "
                             "parameter not determined): no calibration has it (a hand edit?)", "covariance")


class ModelFileError(CalibrationError):
    """A model.json that cannot be used: the file, the key, what is wrong."""

    def __init__(self, path: str | Path, reason: str, key: str | None = None):
        self.path, self.key, self.reason = Path(path), key, reason
        super().__init__(f"{path}: {'' if key is None else f'key {key!r} '}{reason}; re-run ta40-calib "
                         "calibrate to write it")


def model_json(result: CalibrationResult, model_name: str, calibrated_range: JointRange | None = None,
               residual_gp: ResidualGP | None = None) -> str:
    """The text of model.json for a fit (module docstring); ``calibrated_range`` the joints'
    range over the rows the fit kept; its residual GP if any."""
    em = result.error_model
    content = {
        "schema": MODEL_SCHEMA,
        "schema_version": MODEL_SCHEMA_VERSION,
        "model": model_name,
        "robot": {"urdf": "nominal.urdf", "tool_frame": em.robot.tool_frame, "joints": em.joint_names},
        "terms": terms_json(em),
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
        "calibrated_range": None if calibrated_range is None else calibrated_range.to_json(),
        "scatter_mm": position_scatter_mm(result),
        "residual_gp": None if residual_gp is None else residual_gp.to_json(),
    }
    hand_eye = _hand_eye(result)
    if hand_eye is not None:  # a camera on the tool (only then: other model.json are as before)
        content["hand_eye"] = hand_eye.to_json(list(result.measurement.instrument_layout.names))
    return json.dumps(content, indent=1) + "\n"


def terms_json(em: ErrorModel) -> list[dict[str, Any]]:
    """The model's joint terms as model.json holds them: none for a geometric model, whose
    record imports no terms."""
    if not em.has_joint_terms:
        return []
    from .terms.nongeometric import terms_to_json

    return terms_to_json(em.resolved_terms)  # type: ignore[attr-defined]


def _hand_eye(result: CalibrationResult) -> HandEyeRecord | None:
    """:meth:`HandEyeRecord.of` the fit, its module imported only for a camera on the tool."""
    camera_on_tool = "identification.instruments.eye_in_hand", "EyeInHandMeasurement"
    if not instance_of_loaded(result.measurement, *camera_on_tool):
        return None
    from .hand_eye_record import HandEyeRecord

    return HandEyeRecord.of(result)


def position_scatter_mm(result: CalibrationResult) -> float | None:
    """The fit's position scatter per coordinate, mm: sqrt(sum |r|^2 / (3M - p)) over the M
    measured points' residuals r (p the fitted unknowns). For a point with equal weights it is
    sigma; for a pose it is the positions' own, which sigma (whitened over positions and
    rotations together) understates when the model error shows in the positions. None when
    nothing is measured as a point (planes, a camera)."""
    if result.measurement.sigma_unit != "mm" or not result.measurement.position_rows:
        return None
    points = result.point_residuals_mm
    unknowns = len(result.identifiable.indices) + len(result.instrument)
    return float(np.sqrt(np.sum(points**2) / max(points.size - unknowns, 1)))


def _target_names(result: CalibrationResult) -> list[str]:
    """The reflectors' or camera targets' names, in the instrument layout's order (their
    offsets come first there)."""
    names = []
    for p in result.measurement.instrument_layout:
        if p.kind == "offset" and p.frame not in names:
            names.append(p.frame)
    return names


def _targets_json(result: CalibrationResult) -> dict[str, Any] | None:
    if instance_of_loaded(result.measurement, "identification.instruments.board", "BoardMeasurement"):
        return _board_targets_json(result, cast("BoardMeasurement", result.measurement))
    names = _target_names(result)
    if not names or result.joint_covariance is None:
        return None
    k3, p = 3 * len(names), len(result.identifiable.indices)
    kept = list(range(p)) + [p + i for i in range(k3)]
    covariance = result.joint_covariance[np.ix_(kept, kept)]
    return _offsets_json(names, result.instrument[:k3], covariance)


def _board_targets_json(result: CalibrationResult, board: BoardMeasurement) -> dict[str, Any] | None:
    """A board's points as camera targets: their offsets in the tool frame at the fitted board
    pose, the covariance taken through d offsets / d pose (rank 6 in the offsets); with estimated
    intrinsics, theirs too (:mod:`identification.estimated_intrinsics`)."""
    from .estimated_intrinsics import EstimatedIntrinsics
    from .instruments.board_intrinsics import BoardIntrinsicsMeasurement

    if result.joint_covariance is None:
        return None
    offsets, d_offsets = board.tool_targets(result.instrument)
    p = len(result.identifiable.indices)
    jac = np.zeros((p + d_offsets.shape[0], p + d_offsets.shape[1]))
    jac[:p, :p], jac[p:, p:] = np.eye(p), d_offsets
    kept = list(range(p + d_offsets.shape[1]))
    covariance = jac @ result.joint_covariance[np.ix_(kept, kept)] @ jac.T
    targets = _offsets_json([f"target{k + 1}" for k in range(board.count)], offsets, covariance)
    if isinstance(board, BoardIntrinsicsMeasurement):
        intrinsic = list(range(len(kept), len(result.joint_covariance)))
        cross = jac @ result.joint_covariance[np.ix_(kept, intrinsic)]
        own = result.joint_covariance[np.ix_(intrinsic, intrinsic)]
        targets["intrinsics"] = EstimatedIntrinsics(board.intrinsic_names, result.instrument[6:], cross,
                                                    own).to_json()
    return targets


def _offsets_json(names: list[str], offsets_mm: Array, covariance: Array) -> dict[str, Any]:
    return {"names": names, "offsets_mm": np.asarray(offsets_mm).reshape(-1, 3).tolist(),
            "covariance": [[float(c) if np.isfinite(c) else None for c in row] for row in covariance]}


@dataclass(frozen=True, eq=False)
class CalibratedModel:
    """A calibrated arm, geometric errors and joint terms: predictions in the instrument frame."""

    error_model: ErrorModel
    """The model (a :class:`~identification.terms.NonGeometricModel` beyond geometric)."""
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
    calibrated_range: JointRange | None = None
    """Each joint's range over the rows the fit kept (None: a model.json before version 4)."""
    scatter_mm: float | None = None
    """The fit's position scatter per coordinate, mm (:func:`position_scatter_mm`); None when
    no point is measured, or for a model.json before version 4."""
    residual_gp: ResidualGP | None = None
    """For a ``<model>+gp``, the GP over the physical model's residual (base frame)."""
    target_intrinsics: EstimatedIntrinsics | None = None
    """A board calibration's camera intrinsics estimated with the arm, with their covariance
    (:mod:`identification.estimated_intrinsics`); None when they were given (``--camera``)."""
    hand_eye: HandEyeRecord | None = None
    """A camera on the tool: its hand-eye transform, the board's points and their joint covariance
    with the identified parameters (:mod:`identification.hand_eye_record`); None otherwise."""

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
        from .hand_eye_record import read_hand_eye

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
        from .terms.nongeometric import NonGeometricModel, terms_from_json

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
        _check_magnitudes(path, {"parameters": (x, MAX_POSITION_MM), "registration": (rotation, 1.0 + 1e-6),
                                 "registration.translation_mm": (translation, MAX_POSITION_MM),
                                 sigma_key: (np.array([sigma]), MAX_POSITION_MM)}, arrays["covariance"])
        _check_numbers(em, x, arrays["covariance"], rotation, path)
        target_names, offsets, target_covariance, intrinsics = _read_targets(
            get("targets") if version >= 3 else None, len(index), path)
        return cls(em, str(get("model")), x, index, arrays["covariance"], rotation, translation, sigma,
                   str(unit), target_names, offsets, target_covariance,
                   calibrated_range=_read_range(get("calibrated_range") if version >= 4 else None,
                                                em.n_joints, path),
                   scatter_mm=read_scatter(get("scatter_mm") if version >= 4 else None, path),
                   residual_gp=_read_residual_gp(get("residual_gp") if version >= 4 else None, em.n_joints,
                                                 path), target_intrinsics=intrinsics,
                   hand_eye=read_hand_eye(content.get("hand_eye"), len(index), path))

    @classmethod
    def from_result(cls, result: CalibrationResult, name: str = "",
                    calibrated_range: JointRange | None = None,
                    residual_gp: ResidualGP | None = None) -> CalibratedModel:
        """The model of a fit held in memory (with its residual GP, for a ``+gp`` model)."""
        from .hand_eye_record import HandEyeRecord

        targets = _targets_json(result)
        names, offsets, covariance, intrinsics = _read_targets(json.loads(json.dumps(targets)),
                                                   len(result.identifiable.indices), Path("<in memory>"))
        return cls(result.error_model, name, result.x, tuple(result.identifiable.indices), result.covariance,
                   result.registration.rotation, result.registration.translation_mm, result.sigma_mm,
                   result.measurement.sigma_unit, names, offsets, covariance, calibrated_range,
                   position_scatter_mm(result), residual_gp, intrinsics, HandEyeRecord.of(result))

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
        if self.residual_gp is not None:
            base = base + self.residual_gp.mean_mm(q)
        return np.asarray(base @ self.rotation.T + self.translation_mm)

    @property
    def beyond_geometry(self) -> bool:
        """Whether the model holds more than a URDF can: joint terms or a residual GP (a
        geometric model's calibrated.urdf is all of it)."""
        return self.error_model.has_joint_terms or self.residual_gp is not None

    @property
    def term_joints(self) -> tuple[int, ...]:
        """The joints (0-based) that carry a fitted joint term: beyond their calibrated range
        a prediction extrapolates the term (:mod:`identification.workspace`)."""
        return term_joints(self.error_model, self.identified)

    def position_covariance_mm2(self, q_rad: Any, payload_kg: Any = None) -> Array:
        """(N, 3, 3) mm^2: the covariance of each predicted position's error against the true
        arm, instrument frame: R J C J^T R^T from the parameters' covariance (first order),
        plus a residual GP's latent variance (it grows away from the data).
        Every model-error variance belongs here: :meth:`position_std_mm` and
        :meth:`bound_mm` read it."""
        q, payload = self._inputs(q_rad, payload_kg)
        jac = self.error_model.jacobian(self.x, q, columns=self.identified, payload_kg=payload)
        jac = self.rotation @ jac
        covariance = (jac @ self.covariance) @ jac.transpose(0, 2, 1)
        if self.residual_gp is not None:  # its latent variance, the same in each coordinate
            covariance = covariance + self.residual_gp.variance_mm2(q)[:, None, None] * np.eye(3)
        return np.asarray(covariance)

    def position_std_mm(self, q_rad: Any, payload_kg: Any = None) -> Array:
        """1-sigma uncertainty (N,) mm of each predicted position against the true arm:
        sqrt(trace(:meth:`position_covariance_mm2`)) per pose."""
        covariance = self.position_covariance_mm2(q_rad, payload_kg)
        return np.asarray(np.sqrt(np.trace(covariance, axis1=1, axis2=2)))

    def measured_covariance_mm2(self, q_rad: Any, payload_kg: Any = None) -> Array:
        """(N, 3, 3) mm^2: the covariance of a new measurement's difference from the prediction,
        :meth:`position_covariance_mm2` + s^2 I, s the fit's position scatter per coordinate
        (``scatter_mm``; for a model.json before version 4, ``sigma`` in mm)."""
        return self.position_covariance_mm2(q_rad, payload_kg) + self.measured_scatter_mm**2 * np.eye(3)

    @property
    def measured_scatter_mm(self) -> float:
        """The fit's position scatter per coordinate that a new measurement adds, mm:
        the residual GP's noise std where there is one (what it leaves), else ``scatter_mm``,
        or sigma in mm (a model.json before version 4, planes); a camera's (px) is refused."""
        if self.residual_gp is not None:  # what the GP leaves
            return self.residual_gp.noise_std_mm
        scatter = self.scatter_mm if self.scatter_mm is not None else self.sigma_mm
        if scatter is None:
            raise CalibrationError(f"the fit's scatter is {self.sigma:.4g} {self.sigma_unit}, not a length: "
                                   "a measured position's spread is not known in mm (position_std_mm is the "
                                   "model's error)")
        return scatter

    def bound_mm(self, q_rad: Any, probability: float, payload_kg: Any = None) -> Array:
        """(N,) mm: the radius within which a new measurement at each pose falls with
        ``probability`` (module docstring)."""
        return normal_radius_quantile(self.measured_covariance_mm2(q_rad, payload_kg), probability)

    def _target_jacobians(self, q_rad: Any, payload_kg: Any) -> tuple[Array, Array, Array]:
        from .instruments.reflectors import ReflectorsMeasurement

        if not self.target_names:
            raise CalibrationError("this calibration has no reflectors or camera targets: its tool point "
                                   "is positions_mm")
        q, payload = self._inputs(q_rad, payload_kg)
        targets = ReflectorsMeasurement(len(self.target_names), design_offsets_mm=self.target_offsets_mm)
        return targets._jacobians(self.error_model, self.x, self.target_offsets_mm.ravel(), q, self.rotation,
                                  self.identified, payload)

    def target_positions_mm(self, q_rad: Any, payload_kg: Any = None) -> Array:
        """Each reflector's or target's position (N, k, 3) in mm in the instrument frame (for a
        camera: camera 1's optical frame)."""
        points = self._target_jacobians(q_rad, payload_kg)[0]
        return np.asarray(points @ self.rotation.T + self.translation_mm)

    def target_covariance_mm2(self, q_rad: Any, payload_kg: Any = None) -> Array:
        """(N, k, 3, 3) mm^2: the covariance of each predicted target's error against the true
        one, from the covariance of the identified parameters and the offsets (first order)."""
        _, arm, inst = self._target_jacobians(q_rad, payload_kg)
        assert self.target_covariance is not None  # read with the targets
        jac = np.concatenate([arm, inst], axis=2)
        jac = jac.reshape(len(jac), len(self.target_names), 3, -1)
        return np.asarray(np.einsum("nkip,pq,nkjq->nkij", jac, self.target_covariance, jac))

    def target_std_mm(self, q_rad: Any, payload_kg: Any = None) -> Array:
        """1-sigma uncertainty (N, k) mm of each predicted target against the true one:
        sqrt(trace(:meth:`target_covariance_mm2`))."""
        return np.asarray(np.sqrt(np.trace(self.target_covariance_mm2(q_rad, payload_kg), axis1=2, axis2=3)))

    def target_bound_mm(self, q_rad: Any, probability: float, payload_kg: Any = None) -> Array:
        """(N, k) mm: the radius within which a new reading of each reflector falls with
        ``probability``: :meth:`target_covariance_mm2` + s^2 I (as :meth:`bound_mm`)."""
        covariance = self.target_covariance_mm2(q_rad, payload_kg) + self.measured_scatter_mm**2 * np.eye(3)
        return normal_radius_quantile(covariance.reshape(-1, 3, 3), probability).reshape(covariance.shape[:2])

    def target_pixel_jacobians(self, q_rad: Any, camera: CameraIntrinsics,
                               payload_kg: Any = None) -> tuple[Array, Array]:
        """(pixels (N, k, 2) px, d pixel / d (identified parameters, offsets) (N, k, 2, p + 3k)):
        each camera target's predicted pixel in camera 1 (intrinsics ``camera``; the model's
        registration is that camera's pose) and its Jacobian, from
        :class:`~identification.instruments.CameraMeasurement`'s projection; with intrinsics
        estimated with the arm (:attr:`target_intrinsics`), d pixel / d them too (p + 3k + m
        columns, :meth:`determined_target_covariance`'s order)."""
        from .estimation import Registration
        from .instruments.camera import CameraMeasurement

        if self.hand_eye is not None:
            return self._hand_eye_pixels(q_rad, camera, payload_kg)[:2]
        if self.sigma_unit == "px" and not self.target_names:  # a camera on the tool before hand_eye
            raise CalibrationError("this camera calibration has no targets on the tool (a camera on the "
                                   "tool) and its model.json no hand-eye covariance (key 'hand_eye': "
                                   "written before it was kept): re-run ta40-calib calibrate for its pixels' "
                                   "accuracy; predict without --camera gives the tool point in mm")
        if self.sigma_unit != "px" or not self.target_names:
            raise CalibrationError("this calibration is not a camera's: its predictions are positions in mm "
                                   "(target_positions_mm, positions_mm)")
        if self.target_intrinsics is not None and (other := self.target_intrinsics.camera_mismatch(camera)):
            raise CalibrationError(f"--camera is not the camera this calibration estimated ({other}; "
                                   "model.json's targets.intrinsics): pass the camera_info.yaml calibrate "
                                   "wrote beside calibrated.urdf")
        q, payload = self._inputs(q_rad, payload_kg)
        k = len(self.target_names)
        pixels, arm, inst = CameraMeasurement(camera, k, design_offsets_mm=self.target_offsets_mm)._linearize(
            self.error_model, self.x, self.target_offsets_mm.ravel(), q,
            Registration(self.rotation, self.translation_mm), self.identified, payload)
        jac = np.concatenate([arm, inst], axis=2).reshape(len(q), k, 2, -1)
        if self.target_intrinsics is not None:
            in_camera = self.target_positions_mm(q, payload).reshape(-1, 3)
            d_camera = self.target_intrinsics.pixel_jacobian(in_camera, camera).reshape(len(q), k, 2, -1)
            jac = np.concatenate([jac, d_camera], axis=3)
        return pixels.reshape(len(q), k, 2), jac

    def _hand_eye_pixels(self, q_rad: Any, camera: CameraIntrinsics,
                         payload_kg: Any) -> tuple[Array, Array, Array]:
        """A camera on the tool's board pixels, their Jacobian and the points in the camera frame
        (:meth:`identification.hand_eye_record.HandEyeRecord.pixels`)."""
        from .registration import Registration

        assert self.hand_eye is not None  # the caller's branch
        q, payload = self._inputs(q_rad, payload_kg)
        board = Registration(self.rotation, self.translation_mm)  # board <- base
        return self.hand_eye.pixels(self.error_model, self.x, q, board, self.identified, camera, payload)

    @property
    def pixel_target_names(self) -> tuple[str, ...]:
        """The targets whose pixels :meth:`target_pixel_jacobians` predicts: the targets on the
        tool, or a camera on the tool's board points."""
        return self.hand_eye.names if self.hand_eye is not None else self.target_names

    def target_pixels(self, q_rad: Any, camera: CameraIntrinsics, payload_kg: Any = None) -> TargetPixels:
        """:meth:`target_pixel_jacobians` and :meth:`target_in_view` from one projection of the
        poses, for a caller that needs more than one of the pixels' figures (the covariance:
        :meth:`pixel_covariance_px2` of its Jacobian)."""
        from .instruments.camera import in_view

        if self.hand_eye is not None:
            pixels, jac, in_camera = self._hand_eye_pixels(q_rad, camera, payload_kg)
        else:
            pixels, jac = self.target_pixel_jacobians(q_rad, camera, payload_kg)
            in_camera = self.target_positions_mm(q_rad, payload_kg)
        return TargetPixels(pixels, jac, in_view(in_camera, pixels, camera))

    def target_in_view(self, q_rad: Any, camera: CameraIntrinsics,
                       payload_kg: Any = None) -> NDArray[np.bool_]:
        """(N, k) bool: whether camera 1 (or the camera on the tool) sees each predicted target (in
        front of it, inside the image: :func:`~identification.instruments.camera.in_view`)."""
        return self.target_pixels(q_rad, camera, payload_kg).seen

    def target_pixel_covariance_px2(self, q_rad: Any, camera: CameraIntrinsics,
                                    payload_kg: Any = None) -> Array:
        """(N, k, 2, 2) px^2: the covariance of each predicted pixel's error against the true
        arm's, J C J^T with C :attr:`target_covariance` (first order)."""
        return self.pixel_covariance_px2(self.target_pixel_jacobians(q_rad, camera, payload_kg)[1])

    def pixel_covariance_px2(self, jacobian: Array) -> Array:
        """(N, k, 2, 2) px^2: J C J^T for the pixels' ``jacobian`` (N, k, 2, p) (of
        :meth:`target_pixel_jacobians` or :meth:`target_pixels`)."""
        return np.asarray(np.einsum("nkip,pq,nkjq->nkij", jacobian, self.determined_target_covariance(),
                                    jacobian))

    def target_pixel_bound_px(self, q_rad: Any, probability: float, camera: CameraIntrinsics,
                              payload_kg: Any = None) -> Array:
        """(N, k) px: the radius within which a new reading of each target's pixel falls with
        ``probability``: :meth:`target_pixel_covariance_px2` + sigma^2 I, sigma the fit's
        scatter per pixel coordinate, px (:mod:`identification.radius`, in two dimensions)."""
        return self.pixel_bound_px(self.target_pixel_covariance_px2(q_rad, camera, payload_kg), probability)

    def pixel_bound_px(self, covariance_px2: Array, probability: float) -> Array:
        """(N, k) px: :meth:`target_pixel_bound_px` from the pixels' ``covariance_px2`` (N, k, 2, 2)."""
        covariance = covariance_px2 + self.sigma**2 * np.eye(2)
        return normal_radius_quantile(covariance.reshape(-1, 2, 2), probability).reshape(covariance.shape[:2])

    def determined_target_covariance(self) -> Array:
        """:attr:`target_covariance` (with :attr:`target_intrinsics`, the joint covariance of the
        parameters, offsets and intrinsics), refused when it is missing or not determined."""
        covariance = self.target_covariance if self.hand_eye is None else self.hand_eye.covariance
        if covariance is not None and self.target_intrinsics is not None:
            covariance = self.target_intrinsics.joint(covariance)
        if covariance is None or not np.all(np.isfinite(covariance)):
            what, key = (("the target offsets", "targets") if self.hand_eye is None else
                         ("the camera's pose on the tool", "hand_eye"))
            raise CalibrationError(f"the covariance of the identified parameters and {what} is not "
                                   f"determined (model.json key '{key}'): re-run calibrate with more "
                                   "varied poses")
        return covariance

    def joint_corrections(self, q_rad: Any, payload_kg: Any = None) -> Array:
        """dq (N, n): the arm at commanded joints q sits where the geometric part puts q + dq
        (gravity deflection and transmission errors; zeros for a geometric model)."""
        q, payload = self._inputs(q_rad, payload_kg)
        if not self.error_model.has_joint_terms:
            return np.zeros_like(q)
        return self.error_model.joint_corrections(self.x, q, payload)  # type: ignore[attr-defined]


def read_scatter(content: Any, path: Path) -> float | None:
    """model.json's ``scatter_mm``: a positive number, or None."""
    if content is None:
        return None
    if not isinstance(content, (int, float)) or not 0 <= content <= MAX_POSITION_MM:
        raise ModelFileError(path, f"must be a number of mm from 0 to {MAX_POSITION_MM:g} or null, not "
                             f"{content!r}", "scatter_mm")
    return float(content)


def _read_range(content: Any, n_joints: int, path: Path) -> JointRange | None:
    """model.json's ``calibrated_range``, or None."""
    if content is None:
        return None
    try:
        return JointRange.from_json(content, n_joints)
    except CalibrationError as err:
        raise ModelFileError(path, str(err), "calibrated_range") from err


def _read_residual_gp(content: Any, n_joints: int, path: Path) -> ResidualGP | None:
    """model.json's ``residual_gp``, or None."""
    if content is None:
        return None
    from .terms.residual_gp import ResidualGP

    try:
        return ResidualGP.from_json(content, n_joints)
    except CalibrationError as err:
        raise ModelFileError(path, str(err), "residual_gp") from err


def _check_numbers(em: ErrorModel, x: Array, covariance: Array, rotation: Array, path: Path) -> None:
    """model.json's numbers are usable (:mod:`identification.integrity`): each parameter
    plausible, the covariance symmetric positive semi-definite, the registration a rotation."""
    from .determinability import plausible_error_bounds
    from .integrity import check_covariance, check_parameters, check_rotation

    names = list(em.names)
    check_parameters(names, x, em.layout.units, plausible_error_bounds(em), path,
                     lambda name: f"parameters[{names.index(name)}].value")
    check_covariance(covariance, path, "covariance")
    check_rotation(rotation, path, "registration.rotation")


def record_model(record: CalibrationRecord) -> CalibratedModel | None:
    """The complete model of a calibration record: its model.json on its nominal robot; None
    for a record without one (report.json version 2: geometric, calibrated.urdf is all of it).
    Computed once per record (:meth:`~identification.record.CalibrationRecord.answer`)."""
    if not record.model_json:
        return None
    model_json = record.model_json
    return record.answer("model", lambda: CalibratedModel.from_text(
        model_json, record.nominal_robot(), record._side_file(MODEL_JSON)))


def _read_targets(content: Any, n_identified: int,
                  path: Path) -> tuple[tuple[str, ...], Array, Array | None, EstimatedIntrinsics | None]:
    """model.json's ``targets``: (names, offsets (k, 3) mm, covariance, the estimated intrinsics),
    or none."""
    from .estimated_intrinsics import read_estimated_intrinsics
    from .integrity import check_covariance

    if content is None:
        return (), np.zeros((0, 3)), None, None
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
    check_covariance(covariance, path, "targets.covariance")
    return names, offsets, covariance, read_estimated_intrinsics(content.get("intrinsics"), covariance, path)
