"""Joint couplings (``coupled``: harmonics and dq_i = k_ij q_j for joints 2-3 and 5-6).

Independent checks: the term's column against the joint Jacobian times the partner's
angle, by central differences of the plain model; a 7R twin whose joints are coupled as
a cable differential's (a Panda) chooses the term by cross-validation, and a twin
without couplings does not.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from identification.calibrated_model import CalibratedModel
from identification.data import MeasurementSet
from identification.kinematic_errors import ErrorModel
from identification.metrics import rms
from identification.record import CalibrationRecord
from identification.simulation import random_errors, random_instrument
from identification.terms import NonGeometricModel, model_terms
from identification.terms.couplings import DIFFERENTIAL_PAIRS, JointCouplings
from identification.terms.nongeometric import terms_from_json, terms_to_json
from identification.workflow import calibrate_measurements
from ta40_pin.errors import ParameterError
from ta40_pin.robots import load_robot_by_name


def _panda():
    robot = load_robot_by_name("panda")
    return robot.with_tool(robot.tool_frame, pin.SE3(np.eye(3), np.array([0.03, 0.0, 0.05])), "tool")


def test_a_coupling_column_is_the_joint_column_times_the_partners_angle():
    """joint2.coupling3 turns joint 2 by q3 per unit: d(tool)/dk = d(tool)/dq2 * q3."""
    robot = _panda()
    em = NonGeometricModel(robot, model_terms("coupled"))
    q = em.random_configurations(5, seed=1)
    x = np.random.default_rng(0).normal(0.0, 1e-3, em.n_parameters)
    _, jac = em.evaluate(x, q)
    geometric, bent = ErrorModel(robot), q + em.joint_corrections(x, q)
    step = np.zeros(em.n_joints)
    step[1] = 1e-7
    joint2 = (geometric.positions_mm(x[: em.n_geometric], bent + step)
              - geometric.positions_mm(x[: em.n_geometric], bent - step)) / 2e-7
    k = em.layout.index("joint2.coupling3")
    assert np.abs(jac[:, :, k] - q[:, 2:3] * joint2).max() < 1e-5


def test_couplings_round_trip_through_json_and_refuse_a_bad_pair():
    terms = (JointCouplings(((0, 3), (3, 0))),)
    assert terms_from_json(terms_to_json(terms), "model.json") == terms
    with pytest.raises(ParameterError, match="two different joints"):
        JointCouplings(((2, 2),))


def _coupled_twin(coupling_mrad: float, seed: int) -> tuple[MeasurementSet, np.ndarray, np.ndarray]:
    """A Panda with 1 mm / 0.2 deg errors, couplings k ~ N(0, coupling_mrad) per rad, 0.5 mm
    tracker noise: 216 poses over half the joint ranges, 300 held-out poses (true positions)."""
    em = ErrorModel(_panda())
    rng = np.random.default_rng(seed)
    true_x, instrument = random_errors(em, rng), random_instrument(rng)
    k = rng.normal(0.0, coupling_mrad * 1e-3, len(DIFFERENTIAL_PAIRS))
    couplings = JointCouplings().bind(em)
    centre, half = 0.5 * (em.lower_rad + em.upper_rad), 0.25 * (em.upper_rad - em.lower_rad)

    def exact(q: np.ndarray) -> np.ndarray:
        return instrument.apply(em.positions_mm(true_x, q + couplings.basis(q) @ k))

    q_cal, q_val = (rng.uniform(centre - half, centre + half, (n, em.n_joints)) for n in (216, 300))
    data = MeasurementSet(q_cal, exact(q_cal) + rng.normal(0.0, 0.5, (216, 3)), "<coupled panda>")
    return data, q_val, exact(q_val)


@pytest.mark.parametrize("coupling_mrad, chosen", [(3.0, True), (0.0, False)])
def test_auto_chooses_the_couplings_only_when_the_arm_has_them(coupling_mrad, chosen):
    robot = _panda()
    data, q_val, truth = _coupled_twin(coupling_mrad, seed=1)
    calibration = calibrate_measurements(robot, data, model="auto")
    assert calibration.selection is not None
    assert (calibration.selection.chosen == "coupled") is chosen, calibration.selection
    if chosen:
        record = CalibrationRecord.from_calibration(robot, calibration)
        coupled = CalibratedModel.from_text(record.model_json, robot)  # through model.json's terms
        harmonic = CalibratedModel.from_result(calibrate_measurements(robot, data, model="harmonic").result)
        errors = {m.name: rms(m.positions_mm(q_val) - truth) for m in (coupled, harmonic)}
        assert errors["coupled"] < 0.8 * errors[""], errors  # harmonic's name: from_result's default
