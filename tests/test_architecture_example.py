"""The worked example of docs/instruments.md ("Adding a measurement model"), run as the
doc prints it: a laser tracker's noise model (range better than angles) added to the point
measurement, then the whole pipeline on simulated tracker data.

Independent checks: the whitening W_i against the covariance the model states, built
another way (an orthonormal basis per pose, W^T W = C^-1); the fitted noise scale against
1 (the simulated noise is the stated one); the held-out error against the truth, below the
unweighted point fit's on the same data.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from identification.data import MeasurementSet
from identification.instruments import MEASUREMENT_MODELS, PointMeasurement
from identification.kinematic_errors import ErrorModel
from identification.metrics import rms
from identification.simulation import random_errors
from ta40_pin import load_ta40

from .conftest import REPO

TRACKER_MM = np.array([2000.0, 500.0, 300.0])
"""The tracker's position in the robot's base frame: the instrument frame is the base shifted."""


def _example_blocks() -> list[str]:
    text = (REPO / "docs" / "instruments.md").read_text(encoding="utf-8")
    section = text.split("## Adding a measurement model\n", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, re.S)
    assert len(blocks) == 2, "the section has the model, then its use"
    return blocks


@pytest.fixture(scope="module")
def example():
    namespace: dict = {}
    before = dict(MEASUREMENT_MODELS)
    exec(compile(_example_blocks()[0], "docs/instruments.md (model)", "exec"), namespace)
    yield namespace
    MEASUREMENT_MODELS.clear()  # the example registers "tracker": other tests see the two built in
    MEASUREMENT_MODELS.update(before)


def _tracker_data(model, em: ErrorModel, true_x: np.ndarray, q: np.ndarray, seed: int) -> MeasurementSet:
    """Exact positions seen from the tracker, noise drawn in each pose's line-of-sight frame."""
    exact = em.positions_mm(true_x, q) + TRACKER_MM
    distance = np.linalg.norm(exact, axis=1)
    u = exact / distance[:, None]
    n = np.random.default_rng([seed, 7]).normal(size=exact.shape)
    along = np.sum(n * u, axis=1)[:, None] * u
    noisy = exact + along * model.range_noise_mm + (n - along) * (model.angle_noise_rad * distance)[:, None]
    return MeasurementSet(q, noisy, "tracker.csv")


def test_the_whitening_is_the_inverse_square_root_of_the_stated_covariance(example):
    model = example["TrackerMeasurement"]()
    p = np.random.default_rng(3).normal(size=(20, 3)) * 1000.0
    w = model.whitening(MeasurementSet(np.zeros((20, 6)), p))
    for pi, wi in zip(p, w):
        d = np.linalg.norm(pi)
        u = pi / d
        helper = np.eye(3)[np.argmin(np.abs(u))]
        v = np.cross(u, helper) / np.linalg.norm(np.cross(u, helper))
        basis = np.column_stack([u, v, np.cross(u, v)])
        cov = basis @ np.diag([model.range_noise_mm, model.angle_noise_rad * d,
                               model.angle_noise_rad * d]) ** 2 @ basis.T
        np.testing.assert_allclose(wi.T @ wi, np.linalg.inv(cov), rtol=1e-9)


def test_the_pipeline_runs_the_example_and_the_stated_noise_pays_off(example):
    robot = load_ta40()
    em = ErrorModel(robot)
    model = example["TrackerMeasurement"]()
    true_x = random_errors(em, np.random.default_rng(0))
    data = _tracker_data(model, em, true_x, em.random_configurations(150, 0), 0)
    namespace = dict(example, robot=robot, data=data)
    exec(compile(_example_blocks()[1], "docs/instruments.md (use)", "exec"), namespace)
    calibration, record = namespace["calibration"], namespace["record"]

    assert record.measurement.kind == "tracker"
    assert record.measurement.noise == {"range_noise_mm": 0.005, "angle_noise_rad": 2e-5}
    result = calibration.result
    assert 0.8 < result.noise_scale < 1.3  # swapped noise directions would give ~4 or ~0.25

    from identification.workflow import calibrate_measurements

    plain = calibrate_measurements(robot, data, measurement=PointMeasurement(), model="geometric").result
    q_val = em.random_configurations(200, 100)
    truth = em.positions_mm(true_x, q_val) + TRACKER_MM
    tracker_error, plain_error = rms(result.predict_mm(q_val) - truth), rms(plain.predict_mm(q_val) - truth)
    assert tracker_error < 0.8 * plain_error, (tracker_error, plain_error)
