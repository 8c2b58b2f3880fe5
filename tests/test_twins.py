"""Synthetic twins of the real arms where geometric calibration stops at a floor.

The issue names four real data sets (not shared) on which every geometric fit stops at
a floor, and the targets an independent quick fit with joint terms reached:

* a 7R arm with a torso, 2.27 -> 1.75 mm (joint compliance from gravity torques);
* a cable-driven 7R arm, 2.44 -> 2.35 mm (first harmonics);
* a 6R arm with 491 poses, 0.523 -> 0.47 mm;
* a large 6R arm with only 18 poses, 0.539 -> 0.42 mm.

Each twin here is a simulated arm with the same kind of non-geometric error (a
Franka Panda from example-robot-data for the 7R arms, the UR5 and the TA-40 for the 6R
ones), calibrated the way the command line does (``model="auto"``). The test asks what
the real targets ask, as ratios to the geometric floor of the same data: auto ends at
most at the target's fraction of the geometric held-out error. Two pure-geometric twins,
one with 18 poses, check that auto is never worse there (to the 2% that a choice among
nearly equal models can cost). Held-out errors are against the true positions.
"""

from __future__ import annotations

import numpy as np
import pytest

from identification.kinematic_errors import ErrorModel
from identification.simulation import simulate
from identification.workflow import calibrate_measurements, load_robot
from ta40_pin.robots import load_robot_by_name

TWINS = {  # name: (robot, simulation, target / floor of the real arm it stands for)
    "7R with a torso, gravity compliance": (
        "panda", dict(n_poses=300, noise_mm=0.1, deflection_mm=2.0, frozen_joints={0: 0.2}), 1.75 / 2.27),
    "cable-driven 7R, transmission harmonics": (
        "panda", dict(n_poses=300, noise_mm=0.1, harmonic_mrad=0.5), 2.35 / 2.44),
    "6R with 491 poses, both": (
        "ur5", dict(n_poses=491, noise_mm=0.05, deflection_mm=0.3, harmonic_mrad=0.1), 0.47 / 0.523),
    "large 6R with 18 poses, gravity compliance": (
        "ta40", dict(n_poses=18, noise_mm=0.1, deflection_mm=1.0), 0.42 / 0.539),
    "6R, geometric errors only": ("ur5", dict(n_poses=100, noise_mm=0.05), 1.02),
    "large 6R with 18 poses, geometric errors only": ("ta40", dict(n_poses=18, noise_mm=0.1), 1.02),
}


def _held_out_mm(calibration, experiment) -> float:
    error = calibration.result.predict_mm(experiment.heldout.q_rad) - experiment.heldout_true_mm
    return float(np.sqrt(np.mean(np.sum(error**2, axis=1))))


@pytest.mark.parametrize("twin", list(TWINS))
def test_auto_gets_past_the_geometric_floor_of_each_twin_and_never_below_geometric(twin):
    name, simulation, ratio = TWINS[twin]
    robot = load_robot() if name == "ta40" else load_robot_by_name(name)
    experiment = simulate(ErrorModel(robot), n_heldout=300, seed=0, **simulation)
    auto = calibrate_measurements(robot, experiment.calibration, model="auto", force=True)
    geometric = calibrate_measurements(robot, experiment.calibration, model="geometric", force=True)
    held_auto, held_geometric = _held_out_mm(auto, experiment), _held_out_mm(geometric, experiment)
    assert held_auto <= ratio * held_geometric, (auto.selection, held_auto, held_geometric)
    chosen = auto.selection.candidate(auto.selection.chosen)
    assert chosen.cv_rms <= auto.selection.candidate("geometric").cv_rms
    if ratio > 1:  # pure geometric: the rule keeps the geometric model
        assert auto.selection.chosen == "geometric", auto.selection
    else:
        assert auto.selection.chosen != "geometric"


def test_with_18_poses_the_largest_model_over_fits_and_auto_does_not_take_it():
    """The large 6R twin with 18 poses: the first and second harmonics (45 parameters for
    54 equations) fit the noise and predict worse than geometric; auto takes compliance."""
    _, simulation, _ = TWINS["large 6R with 18 poses, gravity compliance"]
    robot = load_robot()
    experiment = simulate(ErrorModel(robot), n_heldout=300, seed=0, **simulation)
    fits = {model: calibrate_measurements(robot, experiment.calibration, model=model, force=True)
            for model in ("geometric", "harmonic", "compliance")}
    held = {model: _held_out_mm(fit, experiment) for model, fit in fits.items()}
    auto = calibrate_measurements(robot, experiment.calibration, model="auto", force=True)
    assert held["harmonic"] > held["geometric"] > 5 * held["compliance"], held
    assert auto.selection.chosen == "compliance"
    assert auto.selection.candidate("harmonic").skipped  # too many parameters for a training fold


OUTSIDE_TWINS = {  # name: (robot, simulation, largest auto / geometric held-out error against the truth)
    "large 6R, a sag of non-linear stiffness": (
        "ta40", dict(n_poses=120, noise_mm=0.05, deflection_mm=0.5, sag="nonlinear"), 0.5),
    "6R, a sag of non-linear stiffness": (
        "ur5", dict(n_poses=300, noise_mm=0.05, deflection_mm=0.3, sag="nonlinear"), 0.5),
    "large 6R, third harmonics": (
        "ta40", dict(n_poses=120, noise_mm=0.05, harmonic_mrad=0.2, harmonic_orders=(3,)), 1.02),
    "6R, third harmonics": (
        "ur5", dict(n_poses=300, noise_mm=0.05, harmonic_mrad=0.2, harmonic_orders=(3,)), 1.02),
}
"""Twins whose joint errors no candidate of ``auto`` holds exactly: a sag dq_i = c_i tau_i |tau_i|
(a joint softer as it is loaded; the compliance model has c_i tau_i) and third harmonics of each
joint's angle (auto's models have the first and second). Auto must still take most of the sag
out (at most half the geometric fit's error: measured 0.27-0.31 over seeds 0-2) and never do
worse than geometric on harmonics it cannot hold (measured 0.81-0.91 on the TA-40, where auto
takes the harmonic model and its first and second harmonics absorb part of the third; 1.000 on
the UR5, where auto keeps geometric); and the accuracy it states must be what it has (0.8-1.25x
the held-out measured RMS, as tests/test_heldout_accuracy.py: measured 0.89-1.04)."""


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("twin", list(OUTSIDE_TWINS))
def test_auto_on_errors_outside_its_models_beats_geometric_and_states_its_accuracy(twin, seed):
    from identification.accuracy import record_prediction
    from identification.calibrated_model import CalibratedModel
    from identification.record import CalibrationRecord

    name, simulation, ratio = OUTSIDE_TWINS[twin]
    robot = load_robot() if name == "ta40" else load_robot_by_name(name)
    experiment = simulate(ErrorModel(robot), n_heldout=400, seed=seed, **simulation)
    auto = calibrate_measurements(robot, experiment.calibration, model="auto", force=True)
    geometric = calibrate_measurements(robot, experiment.calibration, model="geometric", force=True)
    held_auto, held_geometric = _held_out_mm(auto, experiment), _held_out_mm(geometric, experiment)
    record = CalibrationRecord.from_calibration(robot, auto)
    stated = record_prediction(record)[0].heldout_measured_rms_mm
    model = CalibratedModel.from_text(record.model_json, robot)
    measured = float(np.sqrt(np.mean(np.sum((model.positions_mm(experiment.heldout.q_rad)
                                              - experiment.heldout.positions_mm) ** 2, axis=1))))
    print(f"{twin}, seed {seed}: auto {auto.selection.chosen} {held_auto:.4f} mm, geometric "
          f"{held_geometric:.4f} mm ({held_auto / held_geometric:.3f}); stated {stated:.4f} mm, "
          f"measured {measured:.4f} mm ({stated / measured:.3f})")
    assert held_auto <= ratio * held_geometric, (auto.selection.chosen, held_auto, held_geometric)
    assert 0.8 <= stated / measured <= 1.25, (auto.selection.chosen, stated, measured)


def test_the_outside_twins_bend_the_arm_as_stated():
    """Third harmonics shift joint i by a_i sin 3q_i + b_i cos 3q_i; the non-linear sag is
    c_i tau_i |tau_i| with tau_i the lumped sag's torque; a wrong option is refused."""
    from identification.simulation import joint_deflections, true_joint_angles
    from ta40_pin import CalibrationError

    em = ErrorModel(load_robot())
    assert set(em.joint_types) == {"revolute"}
    q = em.random_configurations(5, seed=1)
    harmonics = np.random.default_rng(2).normal(0.0, 1e-3, 2 * em.n_joints)
    shift = true_joint_angles(em, q, None, harmonics, harmonic_orders=(3,)) - q
    np.testing.assert_allclose(shift, harmonics[0::2] * np.sin(3 * q) + harmonics[1::2] * np.cos(3 * q),
                               atol=1e-15)
    compliance = np.random.default_rng(3).uniform(0.5, 1.5, em.n_joints) * 1e-5
    tau = joint_deflections(em, q, np.ones(em.n_joints))
    bent = joint_deflections(em, q, compliance, "nonlinear")
    np.testing.assert_allclose(bent, compliance * tau * np.abs(tau))
    for wrong in (dict(sag="cubic"), dict(harmonic_orders=(0,)), dict(harmonic_orders=())):
        with pytest.raises(CalibrationError):
            simulate(em, 10, 2, **wrong)
    with pytest.raises(CalibrationError, match="harmonics 1 and 2 only"):
        simulate(em, 10, 2, harmonic_mrad=0.1, harmonic_orders=(3,)).true_terms(em.n_joints, 12)
