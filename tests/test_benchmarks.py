"""The benchmarks' own arithmetic, where it reaches into the package (a private name renamed in the
package must fail here, not when someone next runs the benchmark)."""

from __future__ import annotations

import sys

import numpy as np
import pinocchio as pin

from identification.kinematic_errors import ErrorModel
from ta40_pin import load_ta40

from .conftest import REPO

sys.path.insert(0, str(REPO / "benchmarks"))
import bench_speed  # noqa: E402


def test_the_jacobian_benchmarks_augmented_configurations_place_the_tool_where_the_model_does():
    """bench_speed's augmented configurations put the augmented model's tool at the error model's
    tool position (mm), at random errors, pose by pose."""
    em = ErrorModel(load_ta40())
    x = np.random.default_rng(3).normal(scale=1e-3, size=em.n_parameters)
    q = em.random_configurations(4, seed=3)
    aug, fid = em._augmented[0], em._augmented[1]
    data = aug.createData()
    for qa, expected in zip(bench_speed.augmented_configurations(em, x, q), em.positions_mm(x, q)):
        pin.framesForwardKinematics(aug, data, qa)
        np.testing.assert_allclose(data.oMf[fid].translation * 1e3, expected, atol=1e-9)


def test_the_jacobian_benchmark_times_every_method():
    """Section (a) of bench_speed runs end to end on a few poses and times each of its methods."""
    results = bench_speed.bench_jacobian(20, 1, 0)["results"]
    assert {"bare_jacobian", "bare_augmented", "evaluate", "jacobian"} <= set(results)
    assert all(r["us_per_pose"] > 0 for r in results.values())
