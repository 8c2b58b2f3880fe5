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
# # 04 Beyond geometry: a TA-40 at full reach, bending under its payload
#
# A large hydraulic arm deflects under its own weight and under what it carries
# (Meggiolaro, Jaffe & Dubowsky 1999). No generalized error of a frame can hold that:
# the deflection changes with the pose and with the payload, so a geometric
# calibration stops at a **floor**. This notebook
#
# 1. builds a TA-40 whose joints give way under gravity, with a payload of 0 to
#    150 kg on the tool that changes from pose to pose, measured in the outer part of
#    its workspace;
# 2. calibrates it with the geometric model, the compliance model (one compliance
#    per joint against its gravity torque) and `auto` (the choice by cross-validation,
#    what `ta40-calib calibrate` does by default);
# 3. draws the deflection across the workspace, true and identified;
# 4. uses the result: `model.json` and `CalibratedModel`, positions with their
#    uncertainty for any pose and payload.
#
# The true arm's masses are *not* the model's: the fit assumes 1 kg at each link
# origin (the documented lumped-mass option for a URDF without inertias), while the
# truth has a heavy shoulder and a light wrist. The compliances absorb the scale; what
# they cannot absorb is the wrong distribution, and the numbers below show what that
# costs. Units: joints in rad, positions in mm, torques in N m, compliances in rad/(N m).
# Every number quoted is asserted in the cell that computes it; the run takes under a
# minute.

# %%
# %matplotlib inline
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pinocchio as pin

from identification import calibrate_measurements, load_robot, write_calibration
from identification.calibrated_model import CalibratedModel
from identification.data import MeasurementSet
from identification.kinematic_errors import ErrorModel
from identification.metrics import rms
from identification.simulation import random_errors
from identification.terms import NonGeometricModel, Payload, model_terms

np.set_printoptions(precision=4, suppress=True)


def rms_mm(diff_mm):
    "Root mean square of the per-pose distance (N, 3) -> mm."
    return rms(np.asarray(diff_mm))


# %% [markdown]
# ## 1. The true arm: geometric errors, joint compliance, a payload
#
# The truth is a `NonGeometricModel` with the compliance term: the arm at commanded
# joints q sits at q + c * tau(q, payload), tau from Pinocchio's
# `computeGeneralizedGravity`. Its masses: 400, 250, 120, 60 and 30 kg at the origins
# of links 2..6 (none on the base link); the payload's centre of mass 0.2 m beyond
# the tool point. The compliances are those of a stiff hydraulic arm, 2 to
# 4 x 10^-7 rad/(N m) on the shoulder and elbow, less on the wrist.

# %%
robot = load_robot()  # the bundled TA-40, tool frame "tool"
payload_com_m = (0.0, 0.0, 0.2)
true_masses_kg = (0.0, 400.0, 250.0, 120.0, 60.0, 30.0)
truth = NonGeometricModel(robot, model_terms("compliance", Payload(0.0, payload_com_m), masses="lumped",
                                             lumped_masses_kg=true_masses_kg))
rng = np.random.default_rng(4)
compliance = np.array([1e-7, 4e-7, 3e-7, 1e-6, 1e-6, 1e-6])  # rad/(N m); joint 1 is vertical
x_true = np.r_[random_errors(ErrorModel(robot), rng, translation_mm=1.0, rotation_deg=0.1), compliance]
rotation = pin.Quaternion(*rng.normal(size=4)).normalized().toRotationMatrix()  # the tracker, turned
instrument_mm = np.array([3000.0, -1500.0, 500.0])


def outer_poses(n, seed):
    "Poses in the outer part of the workspace: the tool beyond 70% of the reach."
    em = ErrorModel(robot)
    q = em.random_configurations(20 * n, seed=seed)
    reach = np.linalg.norm(em.positions_mm(np.zeros(em.n_parameters), q), axis=1)
    return q[reach > 0.7 * em.reach_mm][:n]


def measure(q, payload_kg, noise_mm=0.05, seed=0):
    "The instrument's view of the true arm, with 0.05 mm noise per coordinate."
    exact = truth.positions_mm(x_true, q, payload_kg) @ rotation.T + instrument_mm
    noise = np.random.default_rng(seed).normal(0.0, noise_mm, exact.shape)
    return MeasurementSet(q, exact + noise, "<TA-40 at full reach>", payload_kg=payload_kg), exact


q_cal, q_val = outer_poses(150, seed=1), outer_poses(300, seed=2)
payload_cal = rng.choice([0.0, 50.0, 100.0, 150.0], len(q_cal))
payload_val = rng.uniform(0.0, 150.0, len(q_val))
calibration_set, _ = measure(q_cal, payload_cal, seed=3)
heldout_set, heldout_true = measure(q_val, payload_val, seed=5)
sag = truth.positions_mm(x_true, q_val, payload_val) - truth.positions_mm(
    np.r_[x_true[:truth.n_geometric], np.zeros(6)], q_val)
print(f"{len(q_cal)} calibration and {len(q_val)} held-out poses, reach {ErrorModel(robot).reach_mm:.0f} mm")
print(f"gravity deflection at the held-out poses: RMS {rms_mm(sag):.2f} mm, max "
      f"{np.linalg.norm(sag, axis=1).max():.2f} mm")
assert len(q_cal) == 150 and len(q_val) == 300
assert 1.0 < rms_mm(sag) < 10.0  # millimetres: far above the 0.05 mm noise

# %% [markdown]
# ## 2. Geometric floor, compliance model, and the choice by cross-validation
#
# The same rows, three ways. `auto` cross-validates every candidate (5 folds) and
# keeps the smallest model that no larger one beats by more than its standard error.

# %%
payload = Payload(0.0, payload_com_m)  # the mass is each row's payload_kg; its centre of mass is known
fits = {name: calibrate_measurements(robot, calibration_set, model=name, payload=payload)
        for name in ("geometric", "compliance", "auto")}
# the compliance model again, told the true mass distribution (--lumped-masses-kg)
fits["compliance, true masses"] = calibrate_measurements(robot, calibration_set, model="compliance",
                                                         payload=payload, masses="lumped",
                                                         lumped_masses_kg=true_masses_kg)
held = {name: rms_mm(fit.complete_model().positions_mm(q_val, payload_val) - heldout_true)
        for name, fit in fits.items()}  # the complete model: joint terms, and a residual GP if auto took one
for name, value in held.items():
    print(f"{name:24s} held-out RMS against the truth: {value:.3f} mm "
          f"({fits[name].result.identifiable.count} parameters)")
selection = fits["auto"].selection
for c in selection.candidates:
    print(f"  candidate {c.name:10s} CV RMS {c.cv_rms:.3f} +- {c.cv_se:.3f} mm")
print(f"auto chose {selection.chosen}: {selection.reason}")
assert held["geometric"] > 1.0  # the floor: over a millimetre
assert held["compliance"] < 0.5 * held["geometric"]  # more than half of it gone, with 1 kg masses
assert held["compliance, true masses"] < 0.1 * held["geometric"]  # with the true distribution: all of it
assert held["auto"] < held["compliance"] and selection.chosen != "geometric"

# %% [markdown]
# (From the command line: `--payload-com-m 0 0 0.2`, the masses in the file's
# `payload_kg` column.) The geometric fit stops at the floor printed above. The
# compliance model with 1 kg
# at every link origin takes away more than half of it: each joint's compliance absorbs
# the scale of its torques, but not that the true masses (400 kg at the shoulder, 30 kg
# at the wrist) weigh differently on each joint. Told the true distribution, the same
# model removes the floor to the noise level: on a large arm, give the masses
# (`--lumped-masses-kg`, or real inertias in the URDF) when they are known. `auto`
# finds that the harmonics of the full model soak up most of what the wrong masses
# leave, and that a Gaussian process over the full model's residual (`full+gp`) takes
# part of the rest: each is taken because its cross-validation error is clearly lower.
#
# The compliances identified with the true masses against the true ones (joint 1's axis is
# vertical, so it carries no torque and the rank test eliminates it):

# %%
result = fits["compliance, true masses"].result
for name, (value, std) in result.estimates.items():
    if name.endswith("compliance"):
        i = result.error_model.layout.index(name) - result.error_model.n_geometric
        print(f"{name}: {value:.3e} +- {std:.1e} rad/(N m) (truth {compliance[i]:.1e})")
eliminated = [e.parameter for e in result.identifiable.eliminated if e.parameter.startswith("joint")]
print("eliminated joint terms:", eliminated)
assert "joint1.compliance" in eliminated

# %% [markdown]
# ## 3. The deflection across the workspace
#
# Shoulder (q2) and elbow (q3) swept over their range, the other joints at 0.3 rad,
# with 150 kg on the tool: the tool's gravity deflection, true and as the
# calibrated compliance model predicts it (its own torques, its own compliances).
# The right panel is what the geometric model leaves: the residual of its fit at each
# held-out pose against the payload.

# %%
q2, q3 = np.meshgrid(np.linspace(-1.8, 1.8, 31), np.linspace(-2.3, 2.3, 31))
grid = np.tile(0.3, (q2.size, 6))
grid[:, 1], grid[:, 2] = q2.ravel(), q3.ravel()
full_payload = np.full(len(grid), 150.0)
rigid = np.r_[x_true[:truth.n_geometric], np.zeros(6)]
true_sag = np.linalg.norm(truth.positions_mm(x_true, grid, full_payload) - truth.positions_mm(rigid, grid),
                          axis=1).reshape(q2.shape)
model = result.error_model
x_fit = result.x
x_fit_rigid = np.r_[x_fit[:model.n_geometric], np.zeros(model.n_parameters - model.n_geometric)]
fit_sag = np.linalg.norm(model.positions_mm(x_fit, grid, full_payload)
                         - model.positions_mm(x_fit_rigid, grid), axis=1).reshape(q2.shape)
geometric_error = np.linalg.norm(fits["geometric"].result.predict_mm(q_val) - heldout_true, axis=1)
compliance_error = np.linalg.norm(result.predict_mm(q_val, payload_val) - heldout_true, axis=1)

fig, axes = plt.subplots(1, 3, figsize=(14, 4))
levels = np.linspace(0.0, max(true_sag.max(), fit_sag.max()), 15)
for ax, values, title in ((axes[0], true_sag, "true deflection"), (axes[1], fit_sag, "identified model")):
    contour = ax.contourf(q2, q3, values, levels=levels, cmap="viridis")
    ax.set_xlabel("q2 (rad)")
    ax.set_ylabel("q3 (rad)")
    ax.set_title(f"{title}, 150 kg (mm)")
fig.colorbar(contour, ax=axes[:2])
axes[2].scatter(payload_val, geometric_error, s=8, label="geometric")
axes[2].scatter(payload_val, compliance_error, s=8, label="compliance")
axes[2].set_xlabel("payload (kg)")
axes[2].set_ylabel("held-out error (mm)")
axes[2].set_title("error left, per held-out pose")
axes[2].legend()
plt.show()
agreement = rms_mm((true_sag - fit_sag).reshape(-1, 1)) / rms_mm(true_sag.reshape(-1, 1))
print(f"deflection map: max {true_sag.max():.2f} mm; the model's map differs by {100 * agreement:.1f}% RMS")
heavy = payload_val > 100
print(f"geometric error at > 100 kg: {rms_mm(geometric_error[heavy, None]):.3f} mm, below 50 kg: "
      f"{rms_mm(geometric_error[payload_val < 50, None]):.3f} mm")
assert agreement < 0.25
assert rms_mm(geometric_error[heavy, None]) > rms_mm(geometric_error[payload_val < 50, None])

# %% [markdown]
# ## 4. Using the result: model.json and CalibratedModel
#
# A URDF cannot carry a compliance. `calibrate` writes `calibrated.urdf` (the best
# geometric approximation: a geometric-only fit of the same rows) and `model.json`,
# the complete model; `CalibratedModel.load` reads it back and predicts tool positions
# in the instrument frame, with their 1-sigma uncertainty, for any pose and payload.
# From the command line: `ta40-calib predict DIR POSES.csv --out OUT.csv`.

# %%
with tempfile.TemporaryDirectory() as tmp:
    out = write_calibration(Path(tmp) / "cal", robot, fits["auto"])
    complete = CalibratedModel.load(out)
    predicted = complete.positions_mm(q_val, payload_val)
    std = complete.position_std_mm(q_val, payload_val)
    dq = complete.joint_corrections(q_val[:3], payload_val[:3])
    written = sorted(p.name for p in out.iterdir())
print("written:", ", ".join(written))
print(f"model.json ({complete.name}) against the fit in memory: "
      f"{np.abs(predicted - fits['auto'].complete_model().positions_mm(q_val, payload_val)).max():.1e} mm")
print(f"held-out RMS {rms_mm(predicted - heldout_true):.3f} mm; predicted 1-sigma per pose "
      f"{std.min():.3f} to {std.max():.3f} mm")
print("joint corrections of the first 3 poses (mrad):\n", 1e3 * dq)
assert "model.json" in written and "calibrated.urdf" in written
assert np.abs(predicted - fits["auto"].complete_model().positions_mm(q_val, payload_val)).max() < 1e-9
print(f"RMS of the predicted 1-sigma {rms_mm(std):.3f} mm against the held-out RMS {held['auto']:.3f} mm")
assert 0.7 < rms_mm(std) / held["auto"] < 1.4  # the stated uncertainty is the error measured
