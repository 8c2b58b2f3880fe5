"""Gravity torques of a serial arm from Pinocchio, for the compliance of large arms.

``gravity_torques(robot, q_rad)`` is Pinocchio's ``computeGeneralizedGravity``: the joint
torques (N m for a revolute joint, N for a prismatic one) that hold the arm still at q,
gravity 9.81 m/s^2 along -z of the model's root frame. Calibration URDFs rarely carry
real inertias, so ``lumped_masses_kg`` replaces them with point masses at the origins of
the links the given joints move (unit masses by default): a crude model whose scale a
compliance absorbs, since deflection is compliance times torque.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from .kinematics import check_configurations
from .robot import Robot

__all__ = ["gravity_torques", "lumped_mass_model"]


def lumped_mass_model(robot: Robot, joints: Sequence[int], masses_kg: ArrayLike | None = None) -> pin.Model:
    """A copy of the robot's model with a point mass at the origin of each joint's link.

    ``joints`` are Pinocchio joint indices; ``masses_kg`` one mass per joint (1 kg each
    by default). Every other link's inertia is set to zero.
    """
    model = pin.Model(robot.model)
    masses = np.ones(len(joints)) if masses_kg is None else np.asarray(masses_kg, float)
    for j in range(1, model.njoints):
        model.inertias[j] = pin.Inertia.Zero()
    for j, m in zip(joints, masses):
        model.inertias[j] = pin.Inertia(float(m), np.zeros(3), np.zeros((3, 3)))
    return model


def gravity_torques(model: pin.Model, q_rad: ArrayLike) -> NDArray[np.float64]:
    """Generalized gravity g(q) of ``model`` for configurations (N, nq): (N, nv)."""
    q, _ = check_configurations(q_rad, model.nq)
    data = model.createData()
    return np.array([pin.computeGeneralizedGravity(model, data, qi) for qi in q])
