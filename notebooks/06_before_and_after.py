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
# # 06 Before and after the robot: planning and compensation
#
# Before touching the robot a user wants to know which poses to measure and what
# accuracy they will give; after calibrating, that the arm goes where it is asked.
# This notebook does both on the TA-40, with a simulated arm standing in for the real
# one:
#
# 1. **plan** 30 poses by an exchange algorithm on the identification Jacobian, against
#    100 random sets of 30;
# 2. **predict** the held-out accuracy of that plan (Cramer-Rao) before any data;
# 3. **rehearse**: 40 simulated arms through the complete default pipeline, to check the
#    prediction and its 95% bound;
# 4. **calibrate** one simulated "real" arm measured at the planned poses;
# 5. **compensate**: joint commands for targets, sent to the true arm, against the
#    nominal commands;
# 6. **ISO 9283** pose accuracy and repeatability at P1..P5, before and after;
# 7. the calibrated **DH table** for a controller.
#
# Units: joints in rad, positions and errors in mm, in the instrument's frame unless
# stated. Every number the text states is asserted in the cell that computes it. The
# source is `06_before_and_after.py` (jupytext percent format), paired with
# `06_before_and_after.ipynb`.

# %%
# %matplotlib inline
import matplotlib.pyplot as plt
import numpy as np

from identification import ErrorModel, MeasurementSet, calibrate_measurements, load_robot
from identification.accuracy import predict_accuracy, predict_from_covariance, record_covariance
from identification.compensation import PinocchioPredictor, compensate
from identification.dh_export import dh_tool_positions_mm, export_calibration, max_difference_mm
from identification.iso9283 import largest_cube, simulated_iso9283
from identification.metrics import rms
from identification.planning import plan_poses
from identification.record import CalibrationRecord
from identification.rehearsal import RehearsalSetup, rehearse
from identification.simulation import random_errors, random_instrument

np.set_printoptions(precision=4, suppress=True)
robot = load_robot()
em = ErrorModel(robot)
NOISE_MM = 0.05

# %% [markdown]
# ## 1. Plan 30 poses
#
# 2,000 candidate poses are drawn uniformly within the joint limits. The exchange
# (DETMAX from a greedy start, rank-3 updates of the information matrix of the 25
# identifiable parameters) keeps the 30 that minimise the predicted held-out error
# (`heldout` criterion, the default of `ta40-calib plan`). The plan is compared with 100
# random sets of 30 from the same candidates.

# %%
plan = plan_poses(em, 30, "heldout", n_candidates=2000, seed=0, noise_mm=NOISE_MM)
print(f"planned: predicted held-out RMS {plan.predicted_rms_mm:.4f} mm; random sets: median "
      f"{plan.random_median_rms_mm:.4f} mm, best {plan.random_rms_mm.min():.4f} mm "
      f"({100 * plan.improvement:.0f}% below the median)")
for key, value in plan.indices.items():
    print(f"  {key}: plan {value:.4g}, random median {np.median(plan.random_indices[key]):.4g}")
assert plan.predicted_rms_mm < plan.random_rms_mm.min()
assert 0.10 < plan.improvement < 0.25  # about 15%: the 25% is not reached at 30 poses
assert all(plan.indices[k] > np.median(plan.random_indices[k]) for k in plan.indices)

# %% [markdown]
# The plan beats every random set, by about 15% on the median: at 30 poses for 25
# parameters a random set is already fair (the 100 random sets span only 0.051-0.060
# mm). The target of 25% is not met at this size; `benchmarks/bench_planning.py`
# shows the gain growing as the set shrinks (over 40% at 12 poses, where random sets
# start to lose parameters).

# %% [markdown]
# ## 2. Predict its accuracy before any data
#
# The estimate's error is normal with covariance C = sigma^2 (J^T J)^-1 (Cramer-Rao);
# at a workspace pose v the prediction is off by J_v delta. Over 500 random poses: the
# expected RMS, the 95th percentile of the error, and the 95% bound of one
# calibration's held-out RMS (`ta40-calib accuracy POSES.csv`).

# %%
prediction = predict_accuracy(em, plan.q_rad, NOISE_MM)
print(f"expected held-out RMS {prediction.rms_mm:.4f} mm, 95th percentile "
      f"{prediction.p95_mm:.4f} mm, 95% bound of a held-out RMS {prediction.rms_bound95_mm:.4f} mm")
assert abs(prediction.rms_mm / plan.predicted_rms_mm - 1) < 0.1  # the same, over another workspace sample

fig, ax = plt.subplots(figsize=(7, 4))
order = np.argsort(prediction.per_pose_rms_mm)
dots = ax.scatter(prediction.workspace_mm[order, 0], prediction.workspace_mm[order, 2],
                  c=prediction.per_pose_rms_mm[order], s=10)
fig.colorbar(dots, label="expected error (mm)")
ax.set_xlabel("x (mm, robot base frame)")
ax.set_ylabel("z (mm)")
ax.set_title("Expected error across the workspace, planned 30 poses")
ax.set_aspect("equal", adjustable="datalim")
plt.show()

# %% [markdown]
# ## 3. Rehearse: 40 simulated arms through the whole pipeline
#
# Each trial draws every one of the 42 generalized errors (1 mm, 0.2 deg), an instrument
# 2-3 m away turned at random, measures the planned poses with 0.05 mm noise and puts a
# 2-10 mm blunder on 5% of the rows; `calibrate_measurements` (what `ta40-calib
# calibrate` runs: registration, outlier rejection, identification) calibrates it, and
# the result is compared with the truth at 200 random poses. Trials run in worker
# processes; `--scheduler tcp://HOST:PORT` runs the same trials, with the same results,
# on a Dask cluster.

# %%
rehearsal = rehearse(RehearsalSetup(plan.q_rad, outlier_fraction=0.05), 40, seed=1, workers=2)
heldout = rehearsal.heldout_rms_mm
print(f"held-out RMS over 40 trials: median {np.median(heldout):.4f} mm, 5-95% "
      f"{np.percentile(heldout, 5):.4f}-{np.percentile(heldout, 95):.4f} mm; "
      f"predicted {rehearsal.predicted_rms_mm:.4f} mm")
found = sum(t.outliers_found for t in rehearsal.trials)
injected = sum(t.outliers_injected for t in rehearsal.trials)
print(f"coverage of the predicted 95% bound ({rehearsal.predicted_bound95_mm:.4f} mm): "
      f"{100 * rehearsal.coverage:.0f}% of trials; blunders found: {found} of {injected}")
assert rehearsal.failures == 0
assert abs(rms(heldout) / rehearsal.predicted_rms_mm - 1) < 0.2
assert rehearsal.coverage >= 0.8

fig, ax = plt.subplots(figsize=(7, 3.5))
ax.hist(heldout, bins=15, color="#1f77b4")
ax.axvline(rehearsal.predicted_rms_mm, color="k", ls="--", label="predicted RMS")
ax.axvline(rehearsal.predicted_bound95_mm, color="#d62728", label="predicted 95% bound")
ax.set_xlabel("held-out RMS of one calibration (mm)")
ax.set_ylabel("trials")
ax.legend()
plt.show()

# %% [markdown]
# The root mean square over trials is within 20% of the prediction (with 2 of the 30
# rows blunders left out, each calibration has 28 poses, so it is slightly above), and
# each trial's held-out RMS stays below the 95% bound of the poses its fit kept in at
# least 80% of the 40 trials.

# %% [markdown]
# ## 4. Calibrate the "real" arm
#
# One more simulated arm, measured at the planned poses: the data a user would bring
# back from the robot.

# %%
rng = np.random.default_rng(2026)
true_x = random_errors(em, rng)
instrument = random_instrument(rng)


def true_arm(q_rad):
    """Where the simulated real arm's tool is, instrument frame (mm)."""
    return instrument.apply(em.positions_mm(true_x, q_rad))


measured = true_arm(plan.q_rad) + rng.normal(0.0, NOISE_MM, (len(plan.q_rad), 3))
calibration = calibrate_measurements(robot, MeasurementSet(plan.q_rad, measured, "<planned poses>"),
                                     model="geometric")
record = CalibrationRecord.from_calibration(robot, calibration)
q_check = em.random_configurations(300, seed=99)
calibrated = PinocchioPredictor(record.calibrated_robot())
achieved = rms(np.array([calibrated(q)[0] for q in q_check]) - true_arm(q_check))
after = predict_from_covariance(*record_covariance(record), n_poses=record.n_poses)
print(f"calibrated: RMS residual {record.residuals.rms_mm:.4f} mm; held-out RMS against the truth "
      f"{achieved:.4f} mm (predicted before any data {prediction.rms_mm:.4f} mm, from the fit "
      f"{after.rms_mm:.4f} mm)")
assert np.percentile(heldout, 1) * 0.8 < achieved < prediction.rms_bound95_mm * 1.2

# %% [markdown]
# ## 5. Compensated joint commands on the true arm
#
# 50 targets the arm can reach, in the instrument frame. For each, the nominal inverse
# kinematics (what a controller without the calibration sends) and the compensated
# command (Newton/LM on the calibrated model, started from the nominal solution, inside
# the joint limits) are sent to the true arm.

# %%
middle, half = (em.lower_rad + em.upper_rad) / 2, 0.4 * (em.upper_rad - em.lower_rad)
targets = true_arm(np.random.default_rng(7).uniform(middle - half, middle + half, (50, 6)))
nominal = PinocchioPredictor(record.nominal_robot(), record.registration.transform())
commands = compensate(calibrated, nominal, targets, em.lower_rad, em.upper_rad)
miss_nominal = np.linalg.norm(true_arm(commands.nominal_q_rad) - targets, axis=1)
miss_compensated = np.linalg.norm(true_arm(commands.q_rad) - targets, axis=1)
print(f"{commands.reachable.sum()} of 50 reachable, largest residual on the calibrated model "
      f"{commands.residual_mm.max():.1e} mm")
print(f"on the true arm: nominal commands miss by {rms(miss_nominal):.3f} mm RMS, "
      f"compensated by {rms(miss_compensated):.4f} mm RMS")
assert commands.reachable.all() and commands.residual_mm.max() < 1e-6
assert rms(miss_compensated) < 1.5 * achieved
assert rms(miss_nominal) > 50 * rms(miss_compensated)

fig, ax = plt.subplots(figsize=(7, 3.5))
ax.semilogy(miss_nominal, "o", color="#7f7f7f", label="nominal commands")
ax.semilogy(miss_compensated, "o", color="#1f77b4", label="compensated commands")
ax.set_xlabel("target")
ax.set_ylabel("distance of the true tool to the target (mm)")
ax.legend()
plt.show()

# %% [markdown]
# ## 6. ISO 9283 at P1..P5
#
# The test cube is the largest about a centre at 55% of the reach that the arm reaches
# at its corners and test points; P1 is its centre, P2-P5 on the diagonal plane at 10% of
# the diagonal from its corners. 30 cycles each, with 0.02 mm of repeatability noise per
# coordinate: pose accuracy AP = |mean attained - commanded|, repeatability
# RP = mean l + 3 S_l.

# %%
cube = largest_cube(PinocchioPredictor(record.nominal_robot()), em.lower_rad, em.upper_rad,
                    np.array([0.55 * em.reach_mm, 0.0, 0.0]), em.reach_mm)
iso = simulated_iso9283(calibrated, nominal, true_arm, record.registration.transform(), cube,
                        em.lower_rad, em.upper_rad, cycles=30, repeatability_mm=0.02, seed=3)
print(f"cube side {cube.side_mm:.0f} mm")
print(f"{'pose':<5}{'AP before':>11}{'AP after':>10}{'RP before':>11}{'RP after':>10}  (mm)")
for j, (b, a) in enumerate(zip(iso.before, iso.after)):
    print(f"P{j + 1:<4}{b.ap_mm:11.3f}{a.ap_mm:10.4f}{b.rp_mm:11.4f}{a.rp_mm:10.4f}")
assert all(a.ap_mm < 0.1 < 1.0 < b.ap_mm for a, b in zip(iso.after, iso.before))
assert all(abs(a.rp_mm / b.rp_mm - 1) < 0.5 for a, b in zip(iso.after, iso.before))

# %% [markdown]
# Calibration takes AP from millimetres to a few hundredths of a millimetre; RP, the
# arm's and the instrument's repeatability, is the same before and after, as it should
# be: calibration does not make an arm repeat better.

# %% [markdown]
# ## 7. The calibrated DH table
#
# `ta40-calib export-dh` writes the calibrated arm as theta offset, d, a, alpha (and
# Hayati's beta where consecutive axes are parallel: the TA-40's joints 2 and 3) with the
# base and tool transforms. It reproduces the calibrated URDF to round-off.

# %%
table = export_calibration(record)
for row in table.joints:
    print(f"{row.name}: theta_offset {row.theta_offset_rad:+.5f} rad, d {row.d_mm:9.3f} mm, "
          f"a {row.a_mm:8.3f} mm, alpha {np.degrees(row.alpha_rad):8.3f} deg, "
          f"beta {row.beta_rad:+.5f} rad"
          + ("  (Hayati)" if row.hayati else ""))
gap = max_difference_mm(table, record.calibrated_robot())
print(f"largest difference to the calibrated URDF over 1000 configurations: {gap:.1e} mm")
assert gap < 1e-6 and [r.hayati for r in table.joints] == [False, True, False, False, False, False]
np.testing.assert_allclose(dh_tool_positions_mm(table, q_check[:5]),
                           [calibrated(q)[0] for q in q_check[:5]], atol=1e-6)
