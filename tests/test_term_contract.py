"""The joint-term contract: a term defined in this file alone runs through the package.

``JointScale`` (a gear-ratio error: joint i turns by (1 + s_i) times its command, so
dq_i = s_i q_i, rad per rad) is one :class:`~identification.terms.JointTerm`, its
:class:`~identification.terms.TermBasis` and one :func:`register_term` line. Nothing in
the package names it; the fit, model.json (written and read back) and the predictions
of :class:`~identification.calibrated_model.CalibratedModel` take it as they take the bundled terms.
The truth is a UR5 with exactly that error (and small geometric errors), measured with
0.05 mm of noise: the fit must give the scales back within their stated standard
deviations, and the loaded model must predict new poses at the noise's level.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pinocchio as pin
import pytest

from identification.calibrated_model import MODEL_JSON, CalibratedModel, model_json
from identification.data import MeasurementSet
from identification.estimation import fit_data
from identification.instruments import PointMeasurement
from identification.kinematic_errors import ErrorModel
from identification.parameters import Parameter
from identification.redundancy import analytical_elimination
from identification.registration import Registration
from identification.terms import TERMS, JointTerm, NonGeometricModel, TermBasis, register_term
from identification.terms.nongeometric import terms_from_json, terms_to_json
from identification.terms.selection import identifiable_for
from ta40_pin.errors import ParameterError
from ta40_pin.robots import load_robot_by_name

POINT = PointMeasurement()
NOISE_MM = 0.05
SCALES = {1: 2e-3, 2: -1.5e-3, 4: 1e-3}
"""The true gear-ratio errors, rad/rad, of chain joints 2, 3 and 5 (0-based keys)."""


@register_term
@dataclass(frozen=True)
class JointScale(JointTerm):
    """dq_i = s_i q_i for each chain joint i (0-based) of ``joints``."""

    joints: tuple[int, ...] = (1, 2, 4)

    kind: ClassVar[str] = "test_joint_scale"

    def bind(self, em: ErrorModel) -> ScaleBasis:
        return ScaleBasis(self, em)

    def to_json(self) -> dict[str, Any]:
        return {"joints": list(self.joints)}

    @classmethod
    def from_json(cls, value: Mapping[str, Any]) -> JointScale:
        return cls(tuple(int(j) for j in value["joints"]))


@dataclass(frozen=True, eq=False)
class ScaleBasis(TermBasis):
    spec: JointScale
    em: ErrorModel

    @cached_property
    def parameters(self) -> tuple[Parameter, ...]:
        return tuple(Parameter(f"joint{j + 1}", "scale", "", "rad/rad") for j in self.spec.joints)

    def basis(self, q_rad: np.ndarray, payload_kg: np.ndarray | None = None) -> np.ndarray:
        out = np.zeros((len(q_rad), self.em.n_joints, len(self.spec.joints)))
        for m, j in enumerate(self.spec.joints):
            out[:, j, m] = q_rad[:, j]
        return out


INSTRUMENT = Registration(pin.exp3(np.array([0.1, -0.2, 0.7])), np.array([1500.0, -200.0, 300.0]))
"""Instrument <- base of the simulated tracker."""


@pytest.fixture(scope="module")
def twin():
    """(error model, true x, noisy calibration data, the fit, its identifiable set)."""
    robot = load_robot_by_name("ur5")
    em = NonGeometricModel(robot, (JointScale(),))
    q = em.random_configurations(300, seed=11)
    geometric = analytical_elimination(ErrorModel(robot), POINT)
    identifiable = identifiable_for(em, geometric, MeasurementSet(q, np.zeros((len(q), 3))), POINT)
    rng = np.random.default_rng(12)
    x = np.zeros(em.n_parameters)
    kept = np.array([i for i in identifiable.indices if i < em.n_geometric])
    x[kept] = rng.normal(0.0, 1.0, len(kept)) * np.where(em.layout.translation_mask[kept], 0.3, 1e-3)
    for j, s in SCALES.items():
        x[em.layout.index(f"joint{j + 1}.scale")] = s
    measured = INSTRUMENT.apply(em.positions_mm(x, q)) + rng.normal(0.0, NOISE_MM, (len(q), 3))
    result, _ = fit_data(em, MeasurementSet(q, measured), POINT, identifiable)
    return em, x, result


def test_the_term_is_registered_under_its_kind_and_its_json_round_trips():
    assert TERMS["test_joint_scale"] is JointScale
    terms = (JointScale((0, 3)),)
    assert terms_to_json(terms) == [{"kind": "test_joint_scale", "joints": [0, 3]}]
    assert terms_from_json(json.loads(json.dumps(terms_to_json(terms))), "model.json") == terms


def test_a_kind_is_registered_once_and_a_term_needs_one():
    class Again(JointScale):
        pass

    with pytest.raises(ParameterError, match="JointScale's already"):
        register_term(Again)

    class Nameless(JointScale):
        kind: ClassVar[str] = ""

    with pytest.raises(ParameterError, match="needs a kind"):
        register_term(Nameless)
    assert TERMS["test_joint_scale"] is JointScale


def test_the_basis_is_the_joint_angles_and_the_term_moves_no_frame(twin):
    em, _, _ = twin
    q = em.random_configurations(4, seed=1)
    basis = em.basis(q)
    assert basis.shape == (4, em.n_joints, 3)
    assert np.array_equal(basis[:, 2, 1], q[:, 2]) and np.count_nonzero(basis[:, 2, [0, 2]]) == 0
    assert not em.has_frame_terms
    assert np.array_equal(em.frame_basis(q), np.zeros((4, em.n_geometric, 3)))


def test_the_fit_gives_the_scales_back_within_their_stated_std(twin):
    """|estimate - truth| < 4 std for each scale (chance of a failure at a right std: 2e-4),
    and the scales are known far better than their size (the test can see them)."""
    em, x, result = twin
    assert result.converged
    assert result.sigma_mm == pytest.approx(NOISE_MM, rel=0.15)
    for j, s in SCALES.items():
        value, std = result.estimates[f"joint{j + 1}.scale"]
        assert abs(value - s) < 4 * std, (j, value, s, std)
        assert std < abs(s) / 20


def test_model_json_written_and_read_back_predicts_new_poses_at_the_noise(twin, tmp_path: Path):
    """model.json holds the term as its JSON; CalibratedModel.load reads it through the
    registry and predicts as the fit does. Without the scales the same model is off by
    far more than the noise: the predictions use the term."""
    em, x, result = twin
    (tmp_path / MODEL_JSON).write_text(model_json(result, "scale"), encoding="utf-8")
    (tmp_path / "nominal.urdf").write_text(em.robot.urdf, encoding="utf-8")
    content = json.loads((tmp_path / MODEL_JSON).read_text(encoding="utf-8"))
    assert content["terms"] == [{"kind": "test_joint_scale", "joints": [1, 2, 4]}]
    model = CalibratedModel.load(tmp_path)
    assert isinstance(model.error_model, NonGeometricModel)
    assert model.error_model.terms == (JointScale(),)
    assert np.array_equal(model.x, result.x)
    q_new = em.random_configurations(200, seed=13)
    truth = INSTRUMENT.apply(em.positions_mm(x, q_new))
    predicted = model.positions_mm(q_new)
    assert np.abs(predicted - result.predict_mm(q_new)).max() < 1e-9
    error_mm = np.linalg.norm(predicted - truth, axis=1)
    assert np.sqrt(np.mean(error_mm**2)) < NOISE_MM
    assert np.all(error_mm < 4 * model.position_std_mm(q_new))  # std: of the 3-D position
    scales = np.array([em.layout.index(f"joint{j + 1}.scale") for j in SCALES])
    x_without = result.x.copy()
    x_without[scales] = 0.0
    without = result.registration.apply(em.positions_mm(x_without, q_new))
    assert np.sqrt(np.mean(np.sum((without - truth) ** 2, axis=1))) > 10 * NOISE_MM
