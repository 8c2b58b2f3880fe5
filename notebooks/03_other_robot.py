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
# # 03 Another robot end to end: a Franka Panda with a laser-tracker reflector
#
# Nothing in the calibration is specific to the TA-40: any serial arm in a URDF, with
# a named frame whose position is measured, goes through the same steps. This
# notebook takes the **Franka Emika Panda** shipped by `example-robot-data` and a
# laser-tracker reflector mounted on its hand, off the hand's axis, and goes from
# nothing to a calibrated URDF:
#
# 1. the robot and the **reflector** (a new tool frame);
# 2. its **error model**: 8 error frames, 48 parameters;
# 3. the **identifiable set**, by the rules and by the rank test, against the
#    classical count, and what changes when the point sits on the last axis;
# 4. a **simulated data set**, written as the CSV files a real experiment would give;
# 5. **calibration and validation** from the command line, and the same with the
#    Python API;
# 6. **accuracy** before and after; the calibrated URDF loaded with plain Pinocchio;
# 7. **outlier rejection** at work on a data set with 5% gross errors;
# 8. how to do the same for **your own arm**.
#
# Units: joint angles in rad, measured positions and translation errors in mm,
# rotation errors in rad; URDF and Pinocchio in metres (the reflector offset below
# is in m). Every number quoted is computed here, and every claim the text makes is
# asserted in the cell that computes it. The run takes a few seconds. Notebook 02
# explains the method on the TA-40 in more depth. The source is `03_other_robot.py`
# (jupytext percent format), paired with `03_other_robot.ipynb`.

# %%
# %matplotlib inline
# "inline" renders with Agg into the notebook: no display is needed.
import subprocess
import sys
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pinocchio as pin
from IPython.display import Markdown, display
from mpl_toolkits.mplot3d.art3d import Line3DCollection
from scipy import stats

import ta40_pin
from identification import (
    ErrorModel,
    MeasurementSet,
    analytical_elimination,
    calibrate_measurements,
    load_robot,
    numerical_elimination,
    read_measurements,
    simulate,
    stacked_jacobian,
    validate,
    write_calibration,
    write_measurements,
)
from identification.metrics import rms
from identification.redundancy import column_scales
from identification.scene import write_scene_html
from ta40_pin.robots import example_robots_dir, load_robot_by_name
from ta40_pin.viewer import show_scene_file

np.set_printoptions(precision=4, suppress=True)
SCENES = Path("scenes")  # 3D scenes written by this notebook (not committed; their still pictures are)


def chi2_band(weights, level=0.999):
    """Central `level` band of S / E[S] for S = sum_i w_i z_i^2, z_i independent N(0, 1)
    (Satterthwaite: chi2_nu / nu, nu = (sum w)^2 / sum w^2). Returns (low, high, nu)."""
    w = np.asarray(weights, float)
    nu = w.sum() ** 2 / (w**2).sum()
    low, high = stats.chi2.ppf([(1 - level) / 2, (1 + level) / 2], nu) / nu
    return float(low), float(high), float(nu)


def cramer_rao_check(fit, q_rad, truth_mm, sigma_mm):
    """Held-out RMS against the truth over its Cramer-Rao prediction, and the 99.9% band
    of that ratio. Every held-out pose sees the one estimation error dx ~ N(0, C), so
    the squared RMS is a weighted sum of chi2_1 terms, one per identified parameter,
    weighted by the eigenvalues of C^1/2 (sum_v J_v^T J_v) C^1/2 (notebook 02)."""
    kept = list(fit.identifiable.indices)
    jac = fit.error_model.jacobian(fit.x, q_rad)[:, :, kept].reshape(-1, len(kept))
    root = np.linalg.cholesky(fit.covariance * (sigma_mm / fit.sigma_mm) ** 2)
    low, high, _ = chi2_band(np.linalg.eigvalsh(root.T @ jac.T @ jac @ root))
    ratio = rms(fit.predict_mm(q_rad) - truth_mm) / fit.predicted_rms_mm(q_rad, sigma_mm=sigma_mm)
    return ratio, np.sqrt(low), np.sqrt(high)


def show_scene(path):
    """Say where a scene file is (any viewer shows this), then show it (a still picture,
    which the notebook keeps, and the live scene in a running Jupyter)."""
    print(f"3D scene written to notebooks/{path.as_posix()}: open it in a browser")
    show_scene_file(path)


# %% [markdown]
# ## 1. The robot and the reflector
#
# `load_robot_by_name("panda")` reads the Panda's URDF from the files the
# `example-robot-data` package installs (its meshes are not needed for kinematics)
# and names `panda_hand` as the default tool frame. The model has 9 joints: the 7 of
# the arm and the two prismatic fingers. Only the joints between the model's root
# and the tool frame form the **chain** that the calibration sees; the fingers
# hang off the hand and move nothing on it.

# %%
panda = load_robot_by_name("panda")
print("URDF:", Path(panda.source).relative_to(example_robots_dir()), "in example-robot-data")
print(f"{panda.nq} joints in the model:", panda.joint_names)
em_hand = ErrorModel(panda)
print(f"chain from the root to {panda.tool_frame!r}: {em_hand.n_joints} joints, "
      f"{set(em_hand.joint_types)}")
print("not in the chain:", [n for n in panda.joint_names if n not in em_hand.joint_names])
print("\njoint limits of the chain (deg):")
for name, low, high in zip(em_hand.joint_names, em_hand.lower_rad, em_hand.upper_rad):
    print(f"  {name:<13} {np.degrees(low):8.1f} .. {np.degrees(high):6.1f}")
assert panda.nq == 9 and em_hand.n_joints == 7 and set(em_hand.joint_types) == {"revolute"}
assert [n for n in panda.joint_names if n not in em_hand.joint_names] == [
    "panda_finger_joint1", "panda_finger_joint2"]

# %% [markdown]
# A laser tracker measures the centre of a spherical reflector. Mounted on the
# hand's axis it would hide two parameters (section 3), so it sits off to the side:
# $(30, 20, 100)$ mm in `panda_hand`'s axes. `Robot.with_tool` returns a **new**
# `Robot` whose URDF has one more link, `reflector`, on a fixed joint; the Panda
# value itself is unchanged. The offset is a `pinocchio.SE3` in metres.

# %%
reflector_offset = pin.SE3(np.eye(3), np.array([0.03, 0.02, 0.10]))  # m, panda_hand axes
robot = panda.with_tool("panda_hand", reflector_offset, "reflector")
print("tool frame:", robot.tool_frame, "| the Panda still measures", panda.tool_frame)
print("added to the URDF:")
print(robot.urdf[robot.urdf.rindex('<link name="reflector"/>'):robot.urdf.rindex("</robot>")])

# Where the reflector is relative to joint 7's axis: the z axis of panda_link7.
q_any = robot.random_configurations(1, seed=0)[0]
link7 = ta40_pin.frame_placements(robot, q_any, "panda_link7")
point_mm = (np.linalg.inv(link7) @ ta40_pin.frame_placements(robot, q_any))[:3, 3] * 1e3
print(f"reflector in panda_link7: {point_mm} mm: {np.hypot(*point_mm[:2]):.1f} mm off "
      f"joint 7's axis, {point_mm[2]:.0f} mm along it")
assert panda.tool_frame == "panda_hand" and robot.tool_frame == "reflector"
assert round(np.hypot(*point_mm[:2]), 1) == round(np.hypot(30, 20), 1) == 36.1  # (30, 20) turned about z

# %% [markdown]
# ## 2. The error model
#
# The generalized error model (Meggiolaro & Dubowsky 2000; notebook 02, section 1)
# puts a small rigid error, 3 translations (mm) and 3 rotations (rad), on every
# error frame of the chain: frame $k$ ($k = 0..6$) is where joint $k+1$ moves, just
# before its motion, turned so that its $z$ axis is the joint axis; frame 7 is the
# tool frame, the reflector. $8 \times 6 = 48$ parameters.
#
# In Pinocchio terms, error frame $k$ is the placement of joint $k+1$'s parent
# joint composed with joint $k+1$'s placement (its URDF `origin`) and the axis
# alignment `em.alignments[k]` (the identity here: every Panda joint turns about
# its own $z$).

# %%
em = ErrorModel(robot)
print(f"{em.n_joints} joints -> {em.n_frames} error frames x 6 = {em.n_parameters} parameters")
print("names:", em.names[:6], "...", em.names[-6:])
print("every alignment is the identity:",
      all(np.allclose(a.homogeneous, np.eye(4)) for a in em.alignments))
assert (em.n_joints, em.n_frames, em.n_parameters) == (7, 8, 48)
assert all(np.allclose(a.homogeneous, np.eye(4)) for a in em.alignments)

model, data = robot.model, robot.model.createData()
q_neutral = pin.neutral(model)
pin.forwardKinematics(model, data, q_neutral)
pin.updateFramePlacements(model, data)
print(f"\n{'error frame':<12} {'what it is':<34} {'origin at q = 0 (mm)':>26}   z axis")
for k, joint in enumerate(em.chain):
    frame = data.oMi[model.parents[joint]] * model.jointPlacements[joint] * em.alignments[k]
    print(f"frame{k:<7} {'before ' + em.joint_names[k]:<34} "
          f"{np.array2string(frame.translation * 1e3, precision=1):>26}   "
          f"{np.array2string(frame.rotation[:, 2], precision=2)}")
tool = data.oMf[robot.tool_frame_id]
print(f"frame{em.n_joints:<7} {'the tool frame: reflector':<34} "
      f"{np.array2string(tool.translation * 1e3, precision=1):>26}   "
      f"{np.array2string(tool.rotation[:, 2], precision=2)}")

# %% [markdown]
# ## 3. What a tracker can identify on this arm
#
# Not all 48 parameters can be told apart by measuring one point. The rules of
# `identification.redundancy` (error frame $k$ has $z$ on joint $k+1$'s axis):
#
# 1. revolute joint $k+1$: frame $k$'s `trans_z` and `rot_z` commute with the
#    joint's rotation and move into frame $k+1$ (2 per revolute joint);
# 2. prismatic joint: 4 per joint (none here);
# 3. position-only measurement: the 3 rotations of the tool frame do not move the
#    point;
# 4. point on the last joint's axis: the two tilts of frame $n-1$ act like sideways
#    translations (2 more).
#
# For a point off the last axis that leaves the classical $4R + 2P + 3$.
# `numerical_elimination` knows no rules: the rank of the column-scaled
# identification Jacobian over 200 random poses (pivoted QR).

# %%
n_revolute, n_prismatic = em.joint_types.count("revolute"), em.joint_types.count("prismatic")
classical = 4 * n_revolute + 2 * n_prismatic + 3
by_rules = analytical_elimination(em, "position")
by_rank = numerical_elimination(em, "position")
print(f"rules: {by_rules.count} identifiable; rank test: {by_rank.count}; "
      f"classical 4R + 2P + 3 = 4*{n_revolute} + 2*{n_prismatic} + 3 = {classical}")

jac = stacked_jacobian(em, "position", n_poses=200, seed=1)
scaled = jac / column_scales(jac)
both = sorted(set(by_rules.indices) | set(by_rank.indices))
ranks = [int(np.linalg.matrix_rank(scaled[:, cols]))
         for cols in (list(by_rules.indices), list(by_rank.indices), both)]
print("rank of the rules' columns, the rank test's, both together:", ranks)
assert by_rules.count == by_rank.count == classical == 31 and ranks == [31, 31, 31]

rows = ["| eliminated | rule | absorbed by (first order) |", "| --- | --- | --- |"]
for e in by_rules.eliminated:
    absorbed = ", ".join(f"{c:+.4g} `{n}`" for n, c in e.absorbed_by)
    rows.append(f"| `{e.parameter}` | {e.rule} | {absorbed or 'nothing: no effect'} |")
display(Markdown("\n".join(rows)))


# %% [markdown]
# The two sets agree in count and span the same directions (together they add
# none), which is how two eliminations are compared: the choice of which member of
# a redundant pair to keep is free.
#
# **A point on the last axis.** The same analysis for three other measured points:
# the hand itself (`panda_hand`, on joint 7's axis), a reflector on the axis 100 mm
# out, and one only 0.5 mm off the axis.

# %%
def with_reflector(xyz_m):
    return ErrorModel(panda.with_tool("panda_hand", pin.SE3(np.eye(3), np.array(xyz_m)), "reflector"))


setups = {
    "reflector (30, 20, 100) mm: this notebook": em,
    "panda_hand: on the axis": em_hand,
    "reflector (0, 0, 100) mm: on the axis": with_reflector([0.0, 0.0, 0.10]),
    "reflector (0.5, 0, 100) mm": with_reflector([0.0005, 0.0, 0.10]),
}
fig, ax = plt.subplots(figsize=(8, 4.5))
print(f"{'measured point':<42} {'rules':>5} {'rank':>5}  singular values 30, 31")
counts, tilt_values = {}, {}
for (label, model_k), marker in zip(setups.items(), "os^v"):
    jac_k = stacked_jacobian(model_k, "position", n_poses=200, seed=1)
    s = np.linalg.svd(jac_k / column_scales(jac_k), compute_uv=False)
    rules_k = analytical_elimination(model_k, "position").count
    rank_k = numerical_elimination(model_k, "position").count
    counts[label], tilt_values[label] = (rules_k, rank_k), s[29:31]
    print(f"{label:<42} {rules_k:>5} {rank_k:>5}  {s[29]:.1e}, {s[30]:.1e}")
    ax.semilogy(np.arange(1, len(s) + 1), np.maximum(s, 1e-18), marker, ms=4, label=label)
ax.axvline(29.5, color="grey", lw=0.8, ls=":")
ax.axvline(31.5, color="grey", lw=0.8, ls=":")
ax.set_xlabel("index of the singular value")
ax.set_ylabel("singular value (column-scaled J)")
ax.set_title("Panda, position of one point, 200 random poses")
ax.legend(fontsize=8)
plt.show()

on_axis = analytical_elimination(setups["reflector (0, 0, 100) mm: on the axis"], "position")
levers_mm = []
for e in on_axis.eliminated:
    if e.parameter in ("frame6.rot_x", "frame6.rot_y"):
        print(f"{e.parameter}: {e.rule}; = {e.absorbed_by[0][1]:+.4g} mm/rad x {e.absorbed_by[0][0]}")
        levers_mm.append(abs(e.absorbed_by[0][1]))
hand_mm = (np.linalg.inv(link7) @ ta40_pin.frame_placements(robot, q_any, "panda_hand"))[2, 3] * 1e3
shrink = tilt_values["reflector (30, 20, 100) mm: this notebook"] / tilt_values["reflector (0.5, 0, 100) mm"]
print(f"panda_hand is {hand_mm:.0f} mm along joint 7's axis; the tilts' singular values at 0.5 mm "
      f"off the axis are {shrink[0]:.0f} and {shrink[1]:.0f} times smaller than at "
      f"{np.hypot(30, 20):.1f} mm (lever ratio {np.hypot(30, 20) / 0.5:.0f})")
assert list(counts.values()) == [(31, 31), (29, 29), (29, 29), (29, 31)]
assert round(hand_mm) == 107 and [round(v) for v in levers_mm] == [207, 207]
assert all(60 < k < 80 for k in shrink), "about 70 times smaller"

# %% [markdown]
# On the axis, rule 4 removes `frame6.rot_x` and `frame6.rot_y`: a tilt of joint 7's
# frame moves the point like a sideways translation with the height along the axis
# (207 mm = 107 mm to the hand + 100 mm) as the lever: $29 = 31 - 2$, and the rank
# test agrees.
#
# At **0.5 mm** off the axis the two answers part: in exact arithmetic the tilts are
# identifiable (rank 31), but their singular values are about 70 times smaller than
# with a 36 mm lever. The rules count a point within `axis_tolerance_mm` (1 mm by
# default) of the axis as on it. The reason, on simulated data (0.05 mm noise, 100
# poses): identified anyway, the tilts come out with standard deviations of about
# 10 mrad, larger than the errors they describe (0.2 deg = 3.5 mrad simulated), and
# the held-out accuracy gains nothing (not 1%).

# %%
em_near = setups["reflector (0.5, 0, 100) mm"]
near = simulate(em_near, n_poses=100, n_heldout=100, noise_mm=0.05, seed=7)
print(f"{'axis_tolerance_mm':>17} {'identified':>10} {'condition':>9} "
      f"{'frame6.rot_x (mrad)':>22} {'held-out vs truth (mm)':>23}")
near_fits = {}
for tolerance_mm in (1.0, 0.0):
    fit = calibrate_measurements(em_near.robot, near.calibration, axis_tolerance_mm=tolerance_mm,
                                 model="geometric").result
    near_fits[tolerance_mm] = fit
    tilt = fit.estimates.get("frame6.rot_x")
    shown = "eliminated" if tilt is None else f"{tilt[0] * 1e3:+.2f} +- {tilt[1] * 1e3:.2f}"
    print(f"{tolerance_mm:17.1f} {fit.identifiable.count:>10} {fit.condition_number:9.1f} "
          f"{shown:>22} {rms(fit.predict_mm(near.heldout.q_rad) - near.heldout_true_mm):23.4f}")
true_tilt = near.true_x[em_near.names.index("frame6.rot_x")]
print(f"true frame6.rot_x: {true_tilt * 1e3:+.2f} mrad")

near_rms = {tol: rms(fit.predict_mm(near.heldout.q_rad) - near.heldout_true_mm)
            for tol, fit in near_fits.items()}
tilt_std = {name: near_fits[0.0].estimates[name][1] for name in ("frame6.rot_x", "frame6.rot_y")}
assert (near_fits[1.0].identifiable.count, near_fits[0.0].identifiable.count) == (29, 31)
assert "frame6.rot_x" not in near_fits[1.0].estimates
assert all(8e-3 < std < 12e-3 for std in tilt_std.values()), "about 10 mrad"
assert all(std > np.radians(0.2) and std > abs(true_tilt) for std in tilt_std.values())
assert near_rms[0.0] > 0.99 * near_rms[1.0], "identifying the tilts gains nothing"

# %% [markdown]
# ## 4. A simulated experiment, as files
#
# `simulate` draws a *true* Panda with all 48 errors at random (1 mm and 0.2 deg
# standard deviations), a tracker 2-3 m away turned at random, 100 calibration and
# 100 held-out poses uniform over the joint limits, and 0.05 mm noise.
# `write_measurements` writes each set as the CSV a real experiment would give:
# header `q1..q7,x,y,z`, joints in chain order in rad, positions in mm in the
# tracker's frame, `#` comment lines. The robot goes to a URDF file too:
# `Robot.urdf` holds its text, reflector included.

# %%
experiment = simulate(em, n_poses=100, n_heldout=100, noise_mm=0.05, seed=7)
instrument = experiment.instrument
print(f"tracker {np.linalg.norm(instrument.translation_mm) / 1e3:.2f} m from the base, "
      f"turned by {np.degrees(np.linalg.norm(pin.log3(instrument.rotation))):.0f} deg")

workspace = tempfile.TemporaryDirectory(prefix="panda-calibration-")
work = Path(workspace.name)
(work / "panda_reflector.urdf").write_text(robot.urdf)
note = "simulated Panda with a reflector; joints rad (chain order), positions mm (tracker)"
write_measurements(work / "calibration.csv", experiment.calibration, note)
write_measurements(work / "heldout.csv", experiment.heldout, note)
print("files:", sorted(p.name for p in work.iterdir()))
assert 2.0 <= np.linalg.norm(instrument.translation_mm) / 1e3 <= 3.0
print("calibration.csv, first lines:")
for line in (work / "calibration.csv").read_text().splitlines()[:4]:
    print("  " + (line if len(line) < 110 else line[:107] + "..."))

# %% [markdown]
# ## 5. Calibrate and validate
#
# **From the command line.** `ta40-calib calibrate` takes the CSV, the URDF and the
# name of the measured frame, and writes `calibrated.urdf`, `report.json` and
# `nominal.urdf` into a new directory; `ta40-calib validate` compares the nominal
# (best-fit registered) and the calibrated model on held-out poses. Below they run
# with `subprocess`; `$WORK` stands for the temporary directory. `--model geometric`
# fits the geometric errors only, as the Python call below does by default (the command
# line chooses the model by cross-validation otherwise: notebook 04).

# %%
executable = Path(sys.executable).with_name("ta40-calib")  # installed with the package
command = [str(executable)] if executable.exists() else [sys.executable, "-m", "identification.cli"]


def ta40_calib(*args):
    "Run ta40-calib with these arguments; print the command and its output."
    print("$ ta40-calib", " ".join(str(a).replace(str(work), "$WORK") for a in args))
    run = subprocess.run([*command, *map(str, args)], capture_output=True, text=True)
    print((run.stdout + run.stderr).replace(str(work), "$WORK"))
    if run.returncode != 0:
        raise RuntimeError(f"ta40-calib exited with status {run.returncode}")


ta40_calib("calibrate", work / "calibration.csv", "--urdf", work / "panda_reflector.urdf",
           "--tool-frame", "reflector", "--model", "geometric", "--out", work / "cli")
ta40_calib("validate", work / "cli" / "calibrated.urdf", work / "heldout.csv")

# %% [markdown]
# `validate` found the nominal robot and its tool frame beside the calibrated URDF
# (`nominal.urdf`, `report.json`); `--urdf` and `--tool-frame` name them otherwise.
#
# **The same in Python** (`identification.workflow`): these are the functions the
# command line calls, and they write the same files, byte for byte.

# %%
robot_from_file = load_robot(work / "panda_reflector.urdf", "reflector")
calib = read_measurements(work / "calibration.csv", n_joints=ErrorModel(robot_from_file).n_joints)
heldout = read_measurements(work / "heldout.csv", n_joints=calib.n_joints)
calibration = calibrate_measurements(robot_from_file, calib, model="geometric")  # outlier rejection on
write_calibration(work / "api", robot_from_file, calibration)
check = validate(work / "api" / "calibrated.urdf", heldout, robot_from_file)

result = calibration.result
print(f"{result.identifiable.count} parameters, {result.n_poses} poses, converged "
      f"{result.converged} after {result.iterations} iterations; RMS residual "
      f"{result.rms_residual_mm:.4f} mm, sigma {result.sigma_mm:.4f} mm; outliers: "
      f"{list(calibration.outliers)}")
identical = {}
for name in ("calibrated.urdf", "report.json", "nominal.urdf"):
    identical[name] = (work / "api" / name).read_bytes() == (work / "cli" / name).read_bytes()
    print(f"{name:<16} identical to the command line's: {identical[name]}")
assert all(identical.values())
assert result.converged and result.identifiable.count == 31 and calibration.outliers == ()

# %% [markdown]
# ## 6. Accuracy, and the calibrated URDF
#
# On the 100 held-out poses: *before* is the nominal Panda registered to the
# tracker by a best-fit rigid transform on these poses themselves (the best an
# uncalibrated arm can do); *after* is the calibrated URDF as written, with no
# fitting. A simulation also knows the truth, so the error of the calibrated model
# against the noise-free positions can be set beside the Cramer-Rao prediction
# $\sqrt{\mathrm{mean}_v\, \sigma^2\, \mathrm{tr}(J_v (J^T J)^{-1} J_v^T)}$.

# %%
predicted_mm = result.predict_mm(heldout.q_rad)
print(f"{'held-out, 100 poses':<46} {'RMS (mm)':>9} {'max (mm)':>9}")
print(f"{'before: nominal, registered':<46} {check.before['rms_mm']:9.4f} {check.before['max_mm']:9.4f}")
print(f"{'after: calibrated.urdf vs measured':<46} {check.after['rms_mm']:9.4f} {check.after['max_mm']:9.4f}")
print(f"{'  the noise alone: sqrt(3) x 0.05 mm':<46} {np.sqrt(3) * 0.05:9.4f}")
truth_error = np.linalg.norm(predicted_mm - experiment.heldout_true_mm, axis=1)
truth_rms = rms(predicted_mm - experiment.heldout_true_mm)
print(f"{'after: calibrated vs noise-free truth':<46} {truth_rms:9.4f} "
      f"{truth_error.max():9.4f}")
print(f"{'  Cramer-Rao prediction (sigma = 0.05 mm)':<46} "
      f"{result.predicted_rms_mm(heldout.q_rad, sigma_mm=0.05):9.4f}")

ratio, low, high = cramer_rao_check(result, heldout.q_rad, experiment.heldout_true_mm, 0.05)
print(f"\nvs truth / Cramer-Rao: {ratio:.3f}; 99.9% band {low:.3f} .. {high:.3f}")
assert low < ratio < high
assert check.after["rms_mm"] < check.before["rms_mm"] / 20
assert np.isclose(check.after["rms_mm"], rms(predicted_mm - heldout.positions_mm))

# %% [markdown]
# `calibrated.urdf` is the Panda's own URDF with the identified errors folded into
# the joint origins, the reflector's fixed joint corrected, and a new root link
# `instrument` (the tracker frame) carrying the registration. Joint names and order
# are kept, fingers included, so a controller loads it like the original. Plain
# Pinocchio, nothing from this project, reproduces the calibration's predictions:

# %%
calibrated = pin.buildModelFromUrdf(str(work / "api" / "calibrated.urdf"))
calibrated_data = calibrated.createData()
print("joints:", list(calibrated.names)[1:])
print("root link:", calibrated.frames[1].name, "| nq =", calibrated.nq, "(fingers included)")
reflector_id = calibrated.getFrameId("reflector")
chain_q = [calibrated.joints[calibrated.getJointId(n)].idx_q for n in em.joint_names]
fk_mm = []
for q_chain in heldout.q_rad:
    q_full = pin.neutral(calibrated)  # fingers closed: they do not move the reflector
    q_full[chain_q] = q_chain
    pin.framesForwardKinematics(calibrated, calibrated_data, q_full)
    fk_mm.append(calibrated_data.oMf[reflector_id].translation * 1e3)
fk_mm = np.array(fk_mm)
print(f"plain Pinocchio vs result.predict_mm, max gap: {np.abs(fk_mm - predicted_mm).max():.1e} mm")
print(f"held-out RMS from plain Pinocchio: {rms(fk_mm - heldout.positions_mm):.4f} mm")
assert calibrated.frames[1].name == "instrument" and calibrated.nq == 9
assert list(calibrated.names)[1:] == panda.joint_names
assert np.abs(fk_mm - predicted_mm).max() < 1e-9

# %% [markdown]
# ## 7. Outlier rejection
#
# Real tracker data has mis-sighted reflectors and broken beams: a few rows off by
# millimetres. Below, 5 of the 100 calibration rows (5%) are displaced by 5 mm in
# random directions and the file is calibrated as before. Outlier rejection is on by
# default (`identification.robust`): a fit reweighted with Cauchy weights, so that
# blunders cannot mask each other, gives each pose a distance standardised by its own
# leverage; the noise level is $\hat\sigma$ = median / 1.5382 (the median of a
# $\chi_3$); a pose is a candidate beyond $\max(K_N \hat\sigma,\ Q_3 + 2.5\,
# \mathrm{IQR})$, where $K_N$ is $K = 4.5$ raised for the sampling spread of that
# median over $N$ poses and the fence follows the data's own tail. Candidates are
# left out only if the leave-one-out prediction error then drops significantly; the
# final fit is a plain one on the rest. `Calibration.outliers` lists them by data row
# (1-based) and file line. Left out, the five cost only the accuracy five fewer poses
# would (the held-out error stays within its Cramer-Rao band); kept, they make the
# calibration several times worse than the noise.

# %%
rng = np.random.default_rng(11)
n_rows = len(calib)
injected = np.sort(rng.choice(n_rows, size=n_rows // 20, replace=False))
directions = rng.normal(size=(len(injected), 3))
directions /= np.linalg.norm(directions, axis=1, keepdims=True)
displaced_mm = calib.positions_mm.copy()
displaced_mm[injected] += 5.0 * directions
write_measurements(work / "calibration_outliers.csv",
                   MeasurementSet(calib.q_rad, displaced_mm), note + "; 5 rows displaced by 5 mm")
dirty = read_measurements(work / "calibration_outliers.csv", n_joints=calib.n_joints)

robust = calibrate_measurements(robot_from_file, dirty, model="geometric")
plain = calibrate_measurements(robot_from_file, dirty, reject_outliers=False, model="geometric")
print("injected rows:            ", [int(i) + 1 for i in injected])
print("reported (row, line, mm): ", [(o.row, o.line, round(o.distance_mm, 2)) for o in robust.outliers])
print("the same rows:", {o.row for o in robust.outliers} == {int(i) + 1 for i in injected})
print(f"robust sigma {robust.sigma_hat_mm:.4f} mm -> threshold {robust.threshold_mm:.3f} mm "
      f"= {robust.threshold_mm / robust.sigma_hat_mm:.2f} sigma_hat")
print(f"\n{'fit on calibration_outliers.csv':<34} {'poses':>5} {'held-out vs truth (mm RMS)':>27}")
for label, fit in (("outliers left out (default)", robust), ("every row (--no-outlier-rejection)", plain)):
    print(f"{label:<34} {fit.result.n_poses:>5} "
          f"{rms(fit.result.predict_mm(heldout.q_rad) - experiment.heldout_true_mm):27.4f}")
print(f"{'clean file, for comparison':<34} {result.n_poses:>5} "
      f"{rms(predicted_mm - experiment.heldout_true_mm):27.4f}")

robust_ratio, low, high = cramer_rao_check(robust.result, heldout.q_rad, experiment.heldout_true_mm, 0.05)
print(f"outliers left out: vs truth / Cramer-Rao {robust_ratio:.3f}; 99.9% band {low:.3f} .. {high:.3f}")
robust_rms = rms(robust.result.predict_mm(heldout.q_rad) - experiment.heldout_true_mm)
plain_rms = rms(plain.result.predict_mm(heldout.q_rad) - experiment.heldout_true_mm)
assert [o.row for o in robust.outliers] == [int(i) + 1 for i in injected] and len(injected) == 5
assert 4.5 <= robust.threshold_mm / robust.sigma_hat_mm < 5.0  # max(K_N, fence / sigma_hat), K_N > K
assert robust.result.n_poses == 95 and low < robust_ratio < high
assert plain_rms > 5 * robust_rms and plain_rms > np.sqrt(3) * 0.05

# %%
distances_mm = np.linalg.norm(robust.result.predict_mm(dirty.q_rad) - dirty.positions_mm, axis=1)
rows_1_based = np.arange(1, n_rows + 1)
is_injected = np.isin(rows_1_based, injected + 1)
fig, ax = plt.subplots(figsize=(8, 3.5))
ax.semilogy(rows_1_based[~is_injected], distances_mm[~is_injected], "o", ms=3, label="clean rows")
ax.semilogy(rows_1_based[is_injected], distances_mm[is_injected], "rx", ms=8, label="displaced by 5 mm")
ax.axhline(robust.threshold_mm, color="k", ls="--", lw=1,
           label=f"threshold {robust.threshold_mm / robust.sigma_hat_mm:.2f} sigma_hat = "
                 f"{robust.threshold_mm:.2f} mm")
ax.set_xlabel("data row")
ax.set_ylabel("distance to the final fit (mm)")
ax.set_ylim(top=50.0)  # room for the legend above the displaced rows
ax.set_title("calibration_outliers.csv: every row against the inlier fit")
ax.legend(fontsize=8, loc="upper center", ncol=3)
plt.show()

# %% [markdown]
# The command line does the same (`ta40-calib calibrate calibration_outliers.csv ...`
# prints the rows it left out) and records them in `report.json` under `outliers`,
# with the threshold under `outlier_rejection`.
#
# **The calibration in 3D.** The scene of `ta40-calib view` is written to
# `scenes/03_panda_calibration.html` (a page that opens in any browser; it embeds the
# Panda's meshes, several MB, so it is not stored in the notebook): the calibrated
# Panda, the nominal one placed by the registration (translucent), measured points,
# predictions and magnified residuals in the tracker's frame. Run in Jupyter, the cell
# shows it inline; under it, the points and residuals as a static figure.

# %%
SCENES.mkdir(exist_ok=True)
scene = write_scene_html(work / "api", SCENES / "03_panda_calibration.html")
show_scene(scene.path)
residuals_mm, factor = result.residuals_mm, scene.scene.residual_scale
tips_mm = calib.positions_mm - residuals_mm + factor * residuals_mm
fig = plt.figure(figsize=(8, 6))
ax = fig.add_subplot(projection="3d")
ax.scatter(*calib.positions_mm.T, s=4, c="k", label=f"measured ({len(calib)} poses)")
ax.add_collection3d(Line3DCollection(np.stack([calib.positions_mm - residuals_mm, tips_mm], axis=1),
                                     colors="tab:red", linewidths=0.8, label=f"residuals x{factor:g}"))
ax.set_box_aspect(np.ptp(np.vstack([calib.positions_mm, tips_mm]), axis=0))
ax.set_xlabel("x (mm)")
ax.set_ylabel("y (mm)")
ax.set_zlabel("z (mm)")
ax.set_title(f"simulated Panda, calibration.csv in the tracker frame: RMS residual "
             f"{result.rms_residual_mm:.3f} mm")
ax.legend(loc="upper left")
plt.show()
assert scene.scene.n_poses == len(calib)

# %% [markdown]
# ## 8. Your own arm
#
# What the calibration needs, and nothing more:
#
# * **a URDF** of the arm, lengths in m (any serial chain of revolute and prismatic
#   joints; `continuous` joints are refused: declare them `revolute` with limits;
#   other branches, like the Panda's fingers, are ignored);
# * **the measured point as a frame**: a link on a fixed joint, added to the URDF
#   or with `Robot.with_tool(parent_link, pinocchio.SE3(...), name)` as above.
#   Naming a link of a moving joint (a flange) works too: `load_robot` then adds a
#   link `tool` at its origin. `ta40-calib parameters --urdf my_arm.urdf
#   --tool-frame reflector` prints what can be identified and why, before you
#   measure anything; a point within 1 mm of the last axis loses its two tilts;
# * **a CSV** per data set: a header `q1,...,qn,x,y,z` with the chain's joints in
#   chain order (`ErrorModel(robot).joint_names`), then one row per pose; joint
#   angles in rad and positions in mm in the instrument's frame
#   (`--angle-unit deg`, `--length-unit m` read other units); `#` starts a comment.
#   Measure varied poses over the whole workspace, several times more equations
#   ($3N$) than parameters, and keep some poses back for validation.
#
# Then `ta40-calib calibrate`, `ta40-calib validate`, and load `calibrated.urdf`
# wherever the nominal URDF was loaded. To give your arm a name like `panda`, add
# its URDF and tool frame to `EXAMPLE_ROBOTS` in `ta40_pin/robots.py`.

# %%
workspace.cleanup()  # the temporary files of this notebook
