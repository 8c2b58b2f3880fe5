# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     notebook_metadata_filter: -jupytext.text_representation.jupytext_version
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 07 From the robot and back: a bag in, a history, drift, a description out
#
# A calibration is not done once. This notebook runs the loop of
# [docs/history-and-export.md](../docs/history-and-export.md) on a simulated TA-40:
#
# 1. **record**: a ROS 2 bag of joint states and a laser tracker, the arm moving from pose
#    to pose and standing still at each, written with `rosbags` as a robot would;
# 2. **import** it (`import-bag`): the still windows, averaged;
# 3. **calibrate** and keep the result in a history database;
# 4. months later, **re-measure** twice: once the same arm, once after a link stretched
#    by 0.3 mm, and **judge the drift** of each against the calibrations' uncertainties;
# 5. **export** the calibrated arm as a ROS description folder.

# %%
import os
import tempfile
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Writer
from rosbags.typesys import Stores, get_typestore

from identification import history
from identification.bags import import_bag
from identification.data import read_measurements
from identification.kinematic_errors import ErrorModel
from identification.record import CalibrationRecord
from identification.ros_export import export_ros
from identification.simulation import simulate
from identification.workflow import calibrate_measurements, load_robot

os.chdir(tempfile.mkdtemp(prefix="ta40-loop-"))  # a scratch directory; paths below are relative to it
work = Path(".")
robot = load_robot()
em = ErrorModel(robot)
truth = simulate(em, 60, 5, noise_mm=0.05, seed=21)  # the true arm and the tracker's place
print("chain joints:", ", ".join(em.joint_names))

# %% [markdown]
# ## 1. A bag, as a robot records it
#
# Joint states at 25 Hz; the arm moves for 0.8 s to each pose and dwells 1.4 s; the
# tracker reports 5 points (0.05 mm noise each) during each dwell, in metres (REP 103).
# `true_x` is the arm the tracker measures: the next sections stretch it.

# %%
TS = get_typestore(Stores.ROS2_HUMBLE)
T = TS.types


def _stamp(t_s):
    ns = int(round(t_s * 1e9))
    time = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
    return T["std_msgs/msg/Header"](stamp=time, frame_id="tracker")


def record_bag(path, true_x, poses, seed):
    """A ROS 2 bag of the arm ``true_x`` visiting ``poses``, measured by the simulated tracker."""
    rng = np.random.default_rng(seed)
    hz, move, dwell = 25.0, 0.8, 1.4
    with Writer(path, version=9) as bag:
        joints = bag.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=TS)
        points = bag.add_connection("/tracker/point", "geometry_msgs/msg/PointStamped", typestore=TS)
        previous, t0 = poses[0], 100.0
        for k, target in enumerate(poses):
            start = t0 + k * (move + dwell)
            for t in start + np.arange(0.0, move + dwell, 1.0 / hz):
                s = min((t - start) / move, 1.0)
                q = previous + (0.5 - 0.5 * np.cos(np.pi * s)) * (target - previous)
                msg = T["sensor_msgs/msg/JointState"](header=_stamp(t), name=em.joint_names, position=q,
                                                      velocity=np.zeros(0), effort=np.zeros(0))
                bag.write(joints, int(t * 1e9), TS.serialize_cdr(msg, "sensor_msgs/msg/JointState"))
            exact = truth.instrument.apply(em.positions_mm(true_x, target[None]))[0]
            for t in start + move + 0.6 + 0.15 * np.arange(5):
                p = (exact + rng.normal(0.0, 0.05, 3)) / 1000.0
                point = T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2])
                msg = T["geometry_msgs/msg/PointStamped"](header=_stamp(t), point=point)
                bag.write(points, int(t * 1e9), TS.serialize_cdr(msg, "geometry_msgs/msg/PointStamped"))
            previous = target
    return path


poses = truth.calibration.q_rad
first_bag = record_bag(work / "first", truth.true_x, poses, seed=1)
print("bag written:", sorted(p.name for p in first_bag.iterdir()))

# %% [markdown]
# ## 2. Import: the still windows, averaged

# %%
imported = import_bag(first_bag, "/joint_states", "/tracker/point", robot, work / "first.csv")
print("\n".join(imported.summary()))
data = read_measurements(work / "first.csv", em.n_joints)
assert len(data) == len(poses)
np.testing.assert_allclose(data.q_rad, poses, atol=1e-9)  # the still poses, in chain order

# %% [markdown]
# ## 3. Calibrate, and keep it in the history

# %%
db = work / "cells.db"


def calibrate_into_history(csv, name, when):
    calibration = calibrate_measurements(robot, read_measurements(csv, em.n_joints), model="geometric")
    directory = CalibrationRecord.from_calibration(robot, calibration).write(work / name)
    return history.append(db, directory, "ta40-cell-1", data_file=csv, created=when)


first = calibrate_into_history(work / "first.csv", "cal-first", "2026-01-10T09:00:00+00:00")
for entry in history.entries(db):
    print(entry.id, entry.created, entry.instrument, entry.model, entry.poses,
          f"residual {entry.residual_rms_mm:.4f} mm")

# %% [markdown]
# ## 4. Months later: the same arm, and an arm that drifted
#
# The re-measure uses new poses and new noise. The drifted arm has frame 3's x error grown
# by 0.3 mm (a stretched link). Each is judged against the first calibration with a
# tolerance of 0.15 mm on the RMS tool-position change over the common calibrated workspace.

# %%
stretched = truth.true_x.copy()
stretched[em.layout.index("frame3.trans_x")] += 0.3
later_poses = simulate(em, 60, 5, seed=22).calibration.q_rad
for name, true_x, seed in (("same", truth.true_x, 2), ("drifted", stretched, 3)):
    bag = record_bag(work / name, true_x, later_poses, seed)
    import_bag(bag, "/joint_states", "/tracker/point", robot, work / f"{name}.csv")
    entry = calibrate_into_history(work / f"{name}.csv", f"cal-{name}", "2026-06-10T09:00:00+00:00")
    drift = history.diff(db, first, entry, tolerance_mm=0.15)
    print(f"{name:8s} change {drift.change_rms_mm:.4f} mm RMS (max {drift.change_max_mm:.4f}), "
          f"uncertainty {drift.uncertainty_mm:.4f} mm, chi2 {drift.chi2:.1f} on {drift.dof} dof "
          f"(p = {drift.p_value:.2g}): {drift.verdict}")
    assert drift.verdict == ("within tolerance" if name == "same" else "drifted")

# %% [markdown]
# The re-measure of the same arm changes by about its uncertainty and is judged within
# tolerance; the stretched arm is found drifted, its chi-square far beyond its degrees of
# freedom. The change of frame 3's x error is the 0.3 mm put in. Parameters correlated
# with it move too: a large z says that a change is real, not which of several correlated
# parameters is to blame.

# %%
stretch = next(p for p in drift.parameters if p.name == "frame3.trans_x")
print(f"frame3.trans_x changed {stretch.change:+.4f} mm (std {stretch.std:.4f}): the 0.3 mm put in")
assert abs(stretch.change - 0.3) < 3 * stretch.std
for p in sorted(drift.parameters, key=lambda p: -abs(p.z) if p.z == p.z else 0)[:3]:
    print(f"{p.name:16s} change {p.change:+.4f} {p.unit} (std {p.std:.4f}), z = {p.z:+.1f}")

# %% [markdown]
# ## 5. Out to the driver

# %%
result = export_ros(work / "cal-drifted", work / "ta40_description")
print("\n".join(str(f) for f in result.files))
print(result.warnings or "nothing the URDF cannot hold")
