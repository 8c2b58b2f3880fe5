"""Predicted accuracy of a calibration: before any data (a pose set) and after (a record).

The estimate's error is, to first order, normal with covariance C (Cramer-Rao): before any
data C = sigma^2 (J^T J)^-1 with J the identification Jacobian of the identifiable
parameters at the planned poses (zero errors; frame 0's errors stand for the instrument
registration, as the estimator has them) and sigma the instrument noise; after a
calibration C is the identified covariance, s^2 (J^T J)^-1 at the estimate on the poses
kept, s the fit's own noise estimate. At a workspace pose v the calibrated prediction is
off by e_v = J_v delta, delta ~ N(0, C). Over a workspace sample V (before any data:
uniform within the joint limits; after a calibration: by default uniform within each
joint's calibrated range, :mod:`identification.workspace`, since joint terms extrapolated
beyond their data are not what the covariance describes):

* ``rms_mm``: sqrt(mean_v trace(J_v C J_v^T)), the model's expected error against the true
  arm, RMS over the workspace (as ``CalibrationResult.predicted_rms_mm``);
* ``p95_mm``: the 95th percentile of |e_v| over poses and estimates (from draws of delta);
* ``rms_bound95_mm``: the 95% bound of one calibration's held-out RMS, sqrt(delta^T M delta)
  with M = mean_v J_v^T J_v: a weighted sum of chi-squares, from draws. A Monte-Carlo
  rehearsal (:mod:`identification.rehearsal`) checks it: the bound should hold for about
  95% of simulated calibrations;
* ``per_pose_rms_mm``: sqrt(trace(J_v C J_v^T)) at each workspace pose, the map of the
  expected error across the workspace (with the poses' nominal tool positions).

These are the error against the true positions: what ``validate`` measures on held-out
data is more, since a measurement scatters about the truth too. After a calibration, with
the fit's per-coordinate scatter sigma (the residual RMS per coordinate; on a real arm
mostly the model error its terms do not capture, not the instrument's noise), a new
measurement m_v differs from the prediction by e_v + n_v, n_v ~ N(0, sigma^2 I):

* ``heldout_measured_rms_mm``: sqrt(mean_v trace(J_v C J_v^T) + 3 sigma^2), the expected
  held-out RMS of |m_v - prediction| (what ``validate`` measures);
* ``measured_p95_mm``: the 95th percentile of |e_v + n_v| over poses and draws.

Before any data the scatter is the instrument's stated noise: a floor, since a real arm adds
the model error its terms leave (which the fit's scatter then shows).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ta40_pin.errors import CalibrationError

from .instruments import MeasurementModel, measurement_model
from .kinematic_errors import ErrorModel
from .linalg import pose_blocks
from .redundancy import IdentifiableSet, analytical_elimination
from .terms.residual_gp import ResidualGP
from .workspace import JointRange, workspace_poses

if TYPE_CHECKING:
    from .record import CalibrationRecord

__all__ = ["AccuracyPrediction", "covariance_draws", "predict_accuracy", "predict_from_covariance",
           "record_covariance", "record_prediction", "record_workspace"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class AccuracyPrediction:
    rms_mm: float
    p95_mm: float
    rms_bound95_mm: float
    workspace_q_rad: Array
    workspace_mm: Array
    """Nominal tool positions of the workspace sample, robot base frame, mm."""
    per_pose_rms_mm: Array
    n_poses: int
    n_parameters: int
    heldout_measured_rms_mm: float | None = None
    measured_p95_mm: float | None = None


def _information(em: ErrorModel, q_rad: Array, columns: list[int], model: MeasurementModel,
                 noise_mm: float, x: Array | None = None) -> Array:
    """J^T W^T W J over the poses (at zero errors, or at the estimate ``x``): a point's rows
    divided by ``noise_mm``, a pose's whitened by its stated noise. In blocks of poses: no
    (N, rows, p) array at 200,000 poses."""
    stated = model.stated_weights()
    weights = np.full(model.rows, 1 / noise_mm) if stated is None else stated
    info = np.zeros((len(columns), len(columns)))
    for block in pose_blocks(len(q_rad)):
        jac = (model.design_jacobian(em, q_rad[block], columns=columns) if x is None
               else em.jacobian(x, q_rad[block], rows=model.rows, columns=columns))
        flat = (jac * weights[None, :, None]).reshape(-1, len(columns))
        info += flat.T @ flat
    return info


def predict_from_covariance(em: ErrorModel, covariance: Array, columns: list[int], x: Array | None = None,
                            n_workspace: int = 500, n_draws: int = 4000, seed: int = 0,
                            n_poses: int = 0, workspace_q_rad: Array | None = None,
                            sigma_mm: float | None = None,
                            residual_variance_mm2: Array | None = None) -> AccuracyPrediction:
    """The prediction (module docstring) of an estimate with ``covariance`` of ``columns``
    over the poses ``workspace_q_rad`` (None: ``n_workspace`` within the joint limits); with
    the fit's scatter ``sigma_mm`` per coordinate, the measured held-out figures too.

    ``residual_variance_mm2`` (one per workspace pose): a residual model's own variance per
    coordinate at each pose (a residual GP's latent variance, the same in x, y and z), added
    to the model's error: to each pose's error and draws, and, as its mean, to the bound of
    one calibration's RMS."""
    x = np.zeros(em.n_parameters) if x is None else x
    q = em.random_configurations(n_workspace, seed=seed + 1) if workspace_q_rad is None else workspace_q_rad
    jv = em.jacobian(x, q, columns=columns)
    per_pose = np.einsum("nip,pq,niq->n", jv, covariance, jv)
    residual = np.zeros(len(q)) if residual_variance_mm2 is None else np.asarray(residual_variance_mm2, float)
    per_pose = per_pose + 3.0 * residual
    rng = np.random.default_rng([seed, 11])
    delta = covariance_draws(covariance, n_draws, rng)
    moment = np.einsum("nip,niq->pq", jv, jv) / len(q)
    rms_draws = np.sqrt(np.einsum("kp,pq,kq->k", delta, moment, delta) + 3.0 * residual.mean())
    model_errors = np.einsum("nip,kp->kni", jv, delta[:500])
    if residual.any():
        gp_draws = rng.standard_normal(model_errors.shape) * np.sqrt(residual)[None, :, None]
        model_errors = model_errors + gp_draws
    errors = np.linalg.norm(model_errors, axis=2)
    measured = None if sigma_mm is None else _measured(model_errors, per_pose, sigma_mm, rng)
    return AccuracyPrediction(
        rms_mm=float(np.sqrt(per_pose.mean())),
        p95_mm=float(np.percentile(errors, 95)),
        rms_bound95_mm=float(np.percentile(rms_draws, 95)),
        workspace_q_rad=q,
        workspace_mm=em.positions_mm(x, q),
        per_pose_rms_mm=np.sqrt(per_pose),
        n_poses=n_poses,
        n_parameters=len(columns),
        heldout_measured_rms_mm=None if measured is None else measured[0],
        measured_p95_mm=None if measured is None else measured[1],
    )


def covariance_draws(covariance: Array, n_draws: int, rng: np.random.Generator) -> Array:
    """(n_draws, p) draws of delta ~ N(0, covariance) (a tiny ridge: a semi-definite one too; one of
    lower rank, as a board's point offsets through its 6-parameter pose, by its eigenvectors)."""
    try:
        factor = np.linalg.cholesky(covariance + 1e-18 * np.trace(covariance) * np.eye(len(covariance)))
    except np.linalg.LinAlgError:
        values, vectors = np.linalg.eigh(covariance)
        factor = vectors * np.sqrt(np.clip(values, 0.0, None))
    return np.asarray(rng.standard_normal((n_draws, len(covariance))) @ factor.T)


def _measured(model_errors: Array, per_pose: Array, sigma_mm: float,
              rng: np.random.Generator) -> tuple[float, float]:
    """(expected held-out measured RMS, 95th percentile of |e + n|), mm: the model's errors
    (draws, poses, 3) plus the scatter n ~ N(0, sigma^2 I) (module docstring)."""
    scatter = rng.normal(0.0, sigma_mm, model_errors.shape)
    p95 = float(np.percentile(np.linalg.norm(model_errors + scatter, axis=2), 95))
    return float(np.sqrt(per_pose.mean() + 3 * sigma_mm**2)), p95


def record_prediction(record: CalibrationRecord,
                      workspace: str | Array = "calibrated") -> tuple[AccuracyPrediction, str]:
    """(prediction, where) of a calibration record over ``workspace`` (a name of
    :data:`identification.workspace.WORKSPACES`, or poses (N, n) rad), with its scatter.
    For a named workspace the answer is kept with the record (:func:`record_covariance`)."""
    if isinstance(workspace, str):
        name = workspace
        return record.answer(f"prediction {name}", lambda: _record_prediction(record, name))
    return _record_prediction(record, workspace)


def _record_prediction(record: CalibrationRecord, workspace: str | Array) -> tuple[AccuracyPrediction, str]:
    em, covariance, columns, x = record_covariance(record)
    if isinstance(workspace, str):
        q, where = record_workspace(record, workspace, em)
    else:
        q, where = np.asarray(workspace, float), f"{len(workspace)} given poses"
    gp = _residual_gp(record)
    return predict_from_covariance(em, covariance, columns, x, n_poses=record.n_poses, workspace_q_rad=q,
                                   sigma_mm=record_scatter_mm(record),
                                   residual_variance_mm2=None if gp is None else gp.variance_mm2(q)), where


def record_scatter_mm(record: CalibrationRecord) -> float | None:
    """The scatter per coordinate a new measurement adds to the complete model's prediction,
    mm: a residual GP's noise where there is one (what it leaves), else model.json's
    ``scatter_mm`` (:func:`identification.calibrated_model.position_scatter_mm`); before model.json
    version 4, sigma."""
    gp = _residual_gp(record)
    if gp is not None:
        return gp.noise_std_mm
    from .calibrated_model import read_scatter  # checked as model.json is read: a number of mm, 0..10 km

    stored = _model_content(record)
    if "scatter_mm" not in stored:
        return record.sigma_mm
    return read_scatter(stored["scatter_mm"], _model_path(record))


def _residual_gp(record: CalibrationRecord) -> ResidualGP | None:
    """The record's residual GP (model.json's ``residual_gp``), or None; one object per record
    (its Cholesky factor is computed once)."""
    return record.answer("residual gp", lambda: _read_residual_gp(record))


def _read_residual_gp(record: CalibrationRecord) -> ResidualGP | None:
    stored = _model_content(record).get("residual_gp")
    if stored is None:
        return None
    try:
        return ResidualGP.from_json(stored, len(record.robot.joints))
    except CalibrationError as err:
        raise CalibrationError(f"{_model_path(record)}: key 'residual_gp' {err}") from err


def _model_content(record: CalibrationRecord) -> dict[str, Any]:
    """model.json's content ({} without one)."""
    try:
        content = json.loads(record.model_json) if record.model_json else {}
    except json.JSONDecodeError as err:
        raise CalibrationError(f"{_model_path(record)}: is not valid JSON ({err.msg})") from err
    return content if isinstance(content, dict) else {}


def _model_path(record: CalibrationRecord) -> Path:
    return Path(record.source).with_name("model.json")


def record_workspace(record: CalibrationRecord, choice: str, em: ErrorModel,
                     n: int = 500) -> tuple[Array, str]:
    """(``n`` workspace poses, what they are) for ``accuracy --calibration``: ``choice`` one
    of :data:`identification.workspace.WORKSPACES`. The calibrated range is model.json's; a
    calibration written before it had one (model.json before version 4, or none) uses the
    range of poses.csv's kept rows, and says so."""
    kept = record.poses.q_rad[~np.asarray(record.poses.outlier, bool)]
    stored = _model_content(record).get("calibrated_range")
    try:
        calibrated = JointRange.of(kept) if stored is None else JointRange.from_json(stored, em.n_joints)
    except CalibrationError as err:
        raise CalibrationError(f"{_model_path(record)}: key 'calibrated_range' {err}") from err
    if choice == "data":  # the data's own joint combinations, which a per-joint box is not
        rows = np.random.default_rng(0).permutation(len(kept))[:n]
        return kept[np.sort(rows)], f"{min(n, len(kept))} of the {len(kept)} poses the fit kept"
    q = workspace_poses(choice, calibrated, em, n)
    if choice == "limits":
        return q, f"{n} poses uniform within the URDF joint limits"
    source = ("model.json" if stored is not None
              else f"the {len(kept)} kept rows of poses.csv: model.json has no calibrated range")
    return q, f"{n} poses uniform within each joint's calibrated range ({source})"


def predict_accuracy(em: ErrorModel, q_rad: Array, noise_mm: float = 0.05,
                     measurement: MeasurementModel | str = "point",
                     identifiable: IdentifiableSet | None = None, n_workspace: int = 500,
                     seed: int = 0) -> AccuracyPrediction:
    """Expected accuracy of a calibration from the poses ``q_rad`` with instrument noise
    ``noise_mm`` (a point's; a pose measurement's model carries its own), before any data.

    Args:
        em: The error model of the arm.
        q_rad: The calibration poses (N, n_joints), rad.
        noise_mm: The instrument's noise, mm (a point's).
        measurement: The instrument's model, or its kind.
        identifiable: The parameters the calibration fits; None: the analytical set.
        n_workspace: Workspace poses over which the accuracy is predicted.
        seed: Seed of those poses.

    Returns:
        The predicted RMS, 95th percentile and 95% bound of the held-out error, mm.
    """
    model = measurement_model(measurement)
    kept = identifiable or analytical_elimination(em, model, 1.0)
    columns = list(kept.indices)
    info = _information(em, np.asarray(q_rad, float), columns, model, noise_mm)
    s = np.linalg.svd(info, compute_uv=False)
    if s[-1] <= 1e-12 * s[0]:
        raise CalibrationError(f"these {len(q_rad)} poses cannot determine all {len(columns)} identifiable "
                               "parameters (the information matrix is singular): add more varied poses")
    covariance = np.asarray(np.linalg.inv(info), dtype=np.float64)
    return predict_from_covariance(em, covariance, columns, None, n_workspace, seed=seed, n_poses=len(q_rad),
                                   sigma_mm=noise_mm)


def record_covariance(record: CalibrationRecord) -> tuple[ErrorModel, Array, list[int], Array]:
    """(error model of the nominal arm, covariance, columns, estimate x) of a calibration
    record: s^2 (J^T J)^-1 at the estimate, on the poses the fit kept (a point measurement).
    The answer is kept with the record (:meth:`~identification.record.CalibrationRecord.answer`)."""
    return record.answer("covariance", lambda: _record_covariance(record))


def _record_covariance(record: CalibrationRecord) -> tuple[ErrorModel, Array, list[int], Array]:
    kind, stated = record.measurement.kind, record.measurement.noise
    if not (kind == "pose" or (kind == "point" and not stated)):  # instruments: their own covariance
        raise CalibrationError(f"{record.source}: the identified covariance of the tool point is computed "
                               f"for a point (equal weights) or a pose measurement, not for {kind} "
                               f"readings{' with a noise model' if kind == 'point' else ''}; ta40-calib "
                               "predict gives each prediction's std (the model's error)")
    from .terms.nongeometric import NonGeometricModel, terms_from_json

    terms = terms_from_json(list(record.model.terms), record.source) if record.model.terms else ()
    em = NonGeometricModel(record.nominal_robot(), terms) if terms else ErrorModel(record.nominal_robot())
    names = list(em.names)
    columns = [names.index(name) for name in record.identifiable]
    x = np.zeros(em.n_parameters)
    for estimate in record.estimates:
        x[names.index(estimate.name)] = estimate.value
    kept = ~np.asarray(record.poses.outlier, bool)
    model = measurement_model(record.measurement.kind, **record.measurement.noise)
    whitened = model.stated_weights() is not None  # a pose's: whitened by its stated noise
    noise = 1.0 if whitened else record.sigma  # a point's: the fitted sigma, mm
    info = _information(em, record.poses.q_rad[kept], columns, model, noise, x)
    if whitened:  # the stated noise scaled by the fitted one (sigma: the position noise, mm)
        info = info / (record.sigma / model.position_sigma_mm(1.0)) ** 2
    covariance = np.asarray(np.linalg.inv(info), dtype=np.float64)
    return em, covariance, columns, x
