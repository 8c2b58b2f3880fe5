"""Meggiolaro's generalized compliance: frame errors linear in the transmitted wrench.

Independent checks: central finite differences of the exact model for every column; the
wrench's moment about each joint axis against Pinocchio's computeGeneralizedGravity (a
second formulation of the same torques); a twin where an offset payload twists and bends
the links, which joint compliance cannot hold and the generalized model removes, and one
with a compliance about the joint axes only, where it gains nothing over joint compliance.
"""

from __future__ import annotations

import numpy as np

from identification.simulation import simulate_wrench_compliant
from identification.terms import NonGeometricModel, Payload
from identification.terms.compliance import GravityCompliance
from identification.terms.generalized import GeneralizedCompliance
from identification.workflow import calibrate_measurements
from ta40_pin.robots import load_robot_by_name

PAYLOAD = Payload(0.0, (0.0, 0.3, 0.1))
"""A payload 0.3 m off the tool's axis: it twists and bends the links out of the arm's plane."""


def test_the_moment_about_each_joint_axis_is_the_gravity_torque():
    robot = load_robot_by_name("ur5")
    em = NonGeometricModel(robot, (GeneralizedCompliance("lumped", None, PAYLOAD),))
    q = em.random_configurations(20, seed=3)
    payload = np.random.default_rng(0).uniform(0.0, 10.0, len(q))
    wrench = em._bases[0].wrenches(q, payload)
    torque = GravityCompliance("lumped", None, PAYLOAD).bind(em).torques(q, payload)
    assert np.abs(wrench[:, :, 5] - torque).max() < 1e-9 * np.abs(torque).max()


def test_every_column_matches_central_differences():
    robot = load_robot_by_name("ur5")
    em = NonGeometricModel(robot, (GeneralizedCompliance("lumped", None, PAYLOAD),))
    rng = np.random.default_rng(1)
    q = em.random_configurations(4, seed=2)
    payload = rng.uniform(0.0, 10.0, len(q))
    x = rng.normal(0.0, 1e-3, em.n_parameters)
    x[em.n_geometric:] = rng.normal(0.0, 1e-5, em.n_parameters - em.n_geometric)
    _, jac = em.evaluate(x, q, payload_kg=payload)
    per_unit = np.abs(em.frame_basis(q, payload)).max(axis=(0, 1))
    steps = np.r_[np.full(em.n_geometric, 1e-6), 1e-6 / np.maximum(per_unit, 1e-3)]  # ~1e-6 of error
    size = np.abs(jac).max(axis=(0, 1))
    for j in range(em.n_parameters):
        dx = np.zeros(em.n_parameters)
        dx[j] = steps[j]
        fd = (em.positions_mm(x + dx, q, payload) - em.positions_mm(x - dx, q, payload)) / (2 * steps[j])
        # round-off of 1000 mm positions over the step; columns below 1e-6 of the largest are zero
        assert np.abs(fd - jac[:, :, j]).max() <= 1e-6 * size[j] + 1e-13 / steps[j] + 1e-6 * size.max(), \
            em.names[j]


def _twin(truth_entries, payload, seed=1):
    robot = load_robot_by_name("ur5")
    calibration, heldout, truth_mm = simulate_wrench_compliant(robot, truth_entries, payload, seed)
    held = {}
    for model in ("compliance", "generalized"):
        fit = calibrate_measurements(robot, calibration, model=model, masses="lumped", payload=payload,
                                     force=True)
        error = fit.result.predict_mm(heldout.q_rad, heldout.payload_kg) - truth_mm
        held[model] = float(np.sqrt(np.mean(np.sum(error**2, axis=1))))
    return held


def test_links_twisted_by_an_offset_payload_need_the_generalized_model():
    """Each of links 2-4 turns about all three axes by 2e-5 rad per N m it carries: the
    joint compliance holds only the turn about the joint axis and stops at a floor five
    times the noise; the generalized model gets to the noise (0.03 mm per coordinate)."""
    entries = {f"frame{k}.rot_{a}_per_m{a}": 2e-5 for k in (1, 2, 3) for a in "xyz"}
    held = _twin(entries, PAYLOAD)
    assert held["compliance"] > 0.1 and held["generalized"] < 0.04, held
    assert held["generalized"] < 0.3 * held["compliance"]


def test_a_joint_compliance_gains_nothing_from_the_generalized_model():
    """The truth's only compliance is about the joint axes (shoulder and elbow): the joint
    model holds it, and the 100 more parameters of the generalized model only add noise."""
    held = _twin({"frame1.rot_z_per_mz": 3e-5, "frame2.rot_z_per_mz": 3e-5}, Payload(0.0, (0.0, 0.0, 0.0)))
    assert held["compliance"] < 0.025, held
    assert held["generalized"] >= held["compliance"]
