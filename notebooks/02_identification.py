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
# # 02 Identification: from the error model to a calibrated URDF
#
# What the `identification` package does, step by step:
#
# 1. the **generalized error model**: 6 small errors on every frame of the chain,
#    and its identification Jacobian, checked against Appendix A;
# 2. **redundancy**: which combinations of the errors the measurements can tell
#    apart, by rules and by a numerical rank test, and why they agree;
# 3. a **simulated calibration** of the TA-40 with a laser tracker 2-3 m away:
#    registration, Levenberg-Marquardt, uncertainties, and held-out accuracy
#    against the Cramer-Rao prediction;
# 4. **real data**: a UR5 measured with a laser tracker, calibrated, written to a
#    URDF that plain Pinocchio loads.
#
# Units: errors in mm and rad, positions in mm (the instrument's and the CSV
# files' unit); Pinocchio and URDF in metres. Names say which (`_mm`, `_m`, `_rad`).
# Every number quoted below is computed in the notebook, and every claim the text
# makes is asserted in the cell that computes it: counts exactly, statistical claims
# within bands derived from the sample sizes, the real arm's accuracy against fits
# that do not share this package's choices. Notebook 01 covers the TA-40 model itself.
# The source is `02_identification.py` (jupytext percent format), paired with
# `02_identification.ipynb`.

# %%
# %matplotlib inline
# "inline" renders with Agg into the notebook: no display is needed.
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
    CalibrationRecord,
    ErrorModel,
    MeasurementSet,
    analytical_elimination,
    calibrate,
    calibrate_measurements,
    load_robot,
    numerical_elimination,
    read_measurements,
    register_points,
    simulate,
    stacked_jacobian,
    validate,
    write_calibration,
    write_report,
)
from identification.metrics import rms
from identification.redundancy import column_scales
from identification.reference import plain_fit
from identification.scene import write_scene_html
from identification.simulation import random_errors
from ta40_pin import appendix_a, load_ta40
from ta40_pin.verify import column_map, error_sensitivities
from ta40_pin.viewer import show_scene_file

np.set_printoptions(precision=4, suppress=True)
SCENES = Path("scenes")  # 3D scenes written by this notebook (not committed; their still pictures are)


def chi2_band(weights, level=0.999):
    """Central `level` band of S / E[S] for S = sum_i w_i z_i^2, z_i independent N(0, 1).

    Satterthwaite: S / E[S] is close to chi2_nu / nu with nu = (sum w)^2 / sum w^2,
    the effective number of degrees of freedom (nu = n for n equal weights).
    Returns (low, high, nu).
    """
    w = np.asarray(weights, float)
    nu = w.sum() ** 2 / (w**2).sum()
    low, high = stats.chi2.ppf([(1 - level) / 2, (1 + level) / 2], nu) / nu
    return float(low), float(high), float(nu)


def show_scene(path):
    """Say where a scene file is (any viewer shows this), then show it (a still picture,
    which the notebook keeps, and the live scene in a running Jupyter)."""
    print(f"3D scene written to notebooks/{path.as_posix()}: open it in a browser")
    show_scene_file(path)


def unit(name):
    return "mm" if ".trans" in name else "rad"


# %% [markdown]
# ## 1. The generalized error model
#
# A real arm differs from its drawing by small rigid errors: a joint axis a little
# tilted, a link a little long, a base mounted a little off. The generalized error
# model (Meggiolaro & Dubowsky 2000) does not guess which: it puts a small rigid
# transform $E_k$ with all 6 degrees of freedom on every **error frame** of the chain,
#
# $$T_{\rm tool} = E_0\, A_1(q_1)\, E_1\, A_2(q_2)\, E_2 \cdots A_n(q_n)\, E_n ,$$
#
# * error frame $k$ ($k = 0 \dots n-1$) is the frame in which joint $k+1$ moves,
#   taken just **before** its motion, turned so that its $z$ axis is the joint axis:
#   `frame{k}.rot_z` is always a rotation about joint $k+1$'s axis;
# * error frame $n$ is the **tool** frame (the measured point is its origin);
# * $E_k = E(t_k, r_k)$ = translate by $t_k$ (mm, along frame $k$'s own axes), then
#   rotate by $r_k$ (rad, a rotation vector): `frame{k}.trans_x|y|z`,
#   `frame{k}.rot_x|y|z`.
#
# For the bundled TA-40 the error frames are exactly its DH frames 0..6, so
# $6 \times 7 = 42$ parameters. `ErrorModel` works from any serial URDF the same way.

# %%
robot = load_ta40()
em = ErrorModel(robot)
print(f"{em.n_joints} joints {em.joint_types}")
print(f"{em.n_frames} error frames x 6 errors = {em.n_parameters} parameters\n")
for k in range(em.n_frames):
    role = (f"pre-motion frame of {em.joint_names[k]}, z on its axis"
            if k < em.n_joints else "the tool frame (measured point at its origin)")
    print(f"frame{k}: {role}")
print("\nparameter names, frame by frame:", em.names[:6], "...", em.names[-6:])
print("units: frame{k}.trans_* in mm, frame{k}.rot_* in rad")
assert (em.n_joints, em.n_frames, em.n_parameters) == (6, 7, 6 * 7)

# %% [markdown]
# Where those frames are: at $q = 0$, the origin and the $z$ axis of each in the base
# frame (read from the TA-40's URDF, which has a link per DH frame). "Pre-motion"
# means frame $k$ moves with joints $1..k$ only: turning joints $k+1..n$ leaves it
# where it is.

# %%
q_zero = np.zeros(em.n_joints)
q_rand = em.random_configurations(1, seed=5)[0]
print(f"{'frame':<7} {'origin at q=0 (mm)':>28}   {'z axis at q=0':>22}   "
      "moved by joints k+1..n (mm)")
for k in range(em.n_frames):
    placement = ta40_pin.frame_placements(robot, q_zero, f"frame{k}")
    q_later = q_zero.copy()
    q_later[k:] = q_rand[k:]  # joints k+1..n (0-based indices k..n-1)
    moved = ta40_pin.frame_placements(robot, q_later, f"frame{k}")
    shift_mm = np.abs(moved - placement).max() * 1e3
    print(f"frame{k:<2} {np.array2string(placement[:3, 3] * 1e3, precision=1):>28}   "
          f"{np.array2string(placement[:3, 2], precision=3):>22}   {shift_mm:.1e}")
    assert shift_mm < 1e-9, f"frame{k} does not move with joints {k + 1}..{em.n_joints}"

# %% [markdown]
# **The identification Jacobian.** To first order, a translation error $t$ of frame
# $k$ moves the tool point $p$ by $R_k t$ and a rotation error $r$ by
# $(R_k r) \times (p - o_k)$, with $R_k, o_k$ the frame's nominal orientation and
# origin. Stacked over the 42 errors this is the $3 \times 42$ identification
# Jacobian $J(q)$, in mm/mm and mm/rad.
#
# `ErrorModel.evaluate(x, q)` returns the tool positions and the **exact** derivative
# at any error vector `x` (not only at zero): it inserts a free-flyer joint at every
# error frame of a copy of the Pinocchio model and reads the derivatives off one
# `computeFrameJacobian` per pose. Three checks: at zero errors it equals the
# sensitivities built from the DH frames above (`ta40_pin.verify.error_sensitivities`);
# at random errors of realistic size it equals central finite differences of the
# exact model; and the first-order prediction $J(q)\,x$ misses the exact displacement
# by a second-order amount.

# %%
x_zero = np.zeros(em.n_parameters)
q_check = em.random_configurations(50, seed=2)
jac0 = em.jacobian(x_zero, q_check)  # (50, 3, 42)
print("J at zero errors vs sensitivities from the DH frames, max gap:",
      f"{np.abs(jac0 - error_sensitivities(robot, q_check)).max():.1e}")

x_random = random_errors(em, np.random.default_rng(3))  # 1 mm, 0.2 deg (std)
positions_mm, jac = em.evaluate(x_random, q_check)
step = 1e-6
fd = np.stack([
    (em.positions_mm(x_random + step * e, q_check)
     - em.positions_mm(x_random - step * e, q_check)) / (2 * step)
    for e in np.eye(em.n_parameters)
], axis=-1)
print("J at random errors vs central differences, max gap (mm per unit):",
      f"{np.abs(fd - jac).max():.1e}")

exact_mm = positions_mm - em.positions_mm(x_zero, q_check)
linear_mm = jac0 @ x_random
print(f"tool displacement by these errors: up to {np.abs(exact_mm).max():.2f} mm; "
      f"first order misses up to {np.abs(linear_mm - exact_mm).max():.3f} mm")
assert np.abs(jac0 - error_sensitivities(robot, q_check)).max() < 1e-9
assert np.abs(fd - jac).max() < 1e-5  # central differences with step 1e-6: round-off
assert np.abs(linear_mm - exact_mm).max() < 0.05 * np.abs(exact_mm).max()

# %% [markdown]
# **Against Appendix A.** The appendix prints $J_{id}$ in closed form but does not
# say which error each of its 42 columns is. `ta40_pin.verify.column_map` finds out
# by comparison (notebook 01 does this against Pinocchio's frame placements; here
# it is done against the error model's own Jacobian). With the column map, the
# corrected closed forms (`appendix_a.identification_jacobian(q, corrected=True)`,
# nine printed entries fixed) equal `ErrorModel.jacobian` at zero errors.

# %%
q_appendix = em.random_configurations(1000, seed=0)
jac_model = em.jacobian(x_zero, q_appendix)
jid_corrected = appendix_a.identification_jacobian(q_appendix, corrected=True)
mapping = column_map(jid_corrected, jac_model)
columns = [em.names.index(f"frame{m.frame}.{m.error}") for m in mapping]
print("Appendix A column -> parameter of the error model:")
for k in range(em.n_frames):
    print("  " + ", ".join(f"{m.col}: {m.error}" for m in mapping if m.frame == k),
          f"  (frame{k})")
gap = np.abs(jid_corrected - jac_model[:, :, columns]).max()
print(f"\ncorrected Appendix A vs ErrorModel.jacobian at {len(q_appendix)} "
      f"configurations, max gap: {gap:.1e} (mm/mm, mm/rad)")

jid_printed = appendix_a.identification_jacobian(q_appendix)
wrong = np.argwhere(np.abs(jid_printed - jac_model[:, :, columns]).max(axis=0) > 1e-9)
print(f"as printed, {len(wrong)} entries differ:",
      ", ".join(f"Jid({r + 1},{c + 1})" for r, c in wrong))
assert gap < 1e-9
assert sorted(f"Jid({r + 1},{c + 1})" for r, c in wrong) == sorted(appendix_a.CORRECTED) and len(wrong) == 9

# %% [markdown]
# ## 2. Redundancy: what the measurements can identify
#
# Not all 42 errors can be told apart by measuring the tool point. Some move it in
# exactly the same way as others, some do not move it at all. The rules
# (`identification.redundancy`, frame $k$ has $z$ on joint $k+1$'s axis):
#
# 1. **revolute joint** $k+1$: frame $k$'s `trans_z` and `rot_z` (along and about the
#    axis) commute with the joint's rotation, so they move exactly into frame $k+1$
#    (2 per revolute joint; a prismatic joint moves 4);
# 2. **position-only measurement**: the tool frame's 3 rotations turn it about the
#    measured point, which does not move;
# 3. **point on the last joint's axis**: tilting frame $n-1$ about its $x$ ($y$)
#    axis moves the point like a sideways translation along $y$ ($x$), with the
#    height $h$ of the point along the axis as the lever: 2 more.
#
# `analytical_elimination` applies these rules and says, for each parameter it
# leaves out, which kept parameters absorb it (`absorbed_by`: one unit of the
# eliminated parameter equals these, to first order; coefficients in mm/rad where a
# rotation becomes a translation). `numerical_elimination` knows no rules: it takes
# the rank and a column-pivoted QR of the column-scaled Jacobian stacked over 200
# random poses.

# %%
by_rules = analytical_elimination(em, "position")
by_rank = numerical_elimination(em, "position")
print("TA-40, position measurement, tool point on the joint-6 axis:")
print(f"  rules: {by_rules.count} identifiable, {len(by_rules.eliminated)} eliminated")
print(f"  rank:  {by_rank.count} identifiable, {len(by_rank.eliminated)} eliminated")
assert by_rules.count == by_rank.count == 25 and len(by_rules.eliminated) == len(by_rank.eliminated) == 17


def elimination_table(kept):
    rows = ["| eliminated | rule | absorbed by (first order) |", "| --- | --- | --- |"]
    for e in kept.eliminated:
        absorbed = ", ".join(f"{c:+.6g} `{n}`" for n, c in e.absorbed_by)
        rows.append(f"| `{e.parameter}` | {e.rule} | {absorbed or 'nothing: no effect'} |")
    return Markdown("\n".join(rows))


display(elimination_table(by_rules))

# %% [markdown]
# The rank test finds the same number but does not always keep the same
# parameters: which member of a redundant pair to keep is a free choice. For
# instance both keep one of `frame5.trans_x` and `frame5.rot_y` (the lever of
# rule 3), not necessarily the same one. Its eliminations, for comparison:

# %%
display(elimination_table(by_rank))
only_rules = sorted(set(by_rules.names) - set(by_rank.names))
only_rank = sorted(set(by_rank.names) - set(by_rules.names))
print("kept by the rules only:", only_rules)
print("kept by the rank test only:", only_rank)
for kept in (by_rules, by_rank):
    assert len({"frame5.trans_x", "frame5.rot_y"} & set(kept.names)) == 1

# %% [markdown]
# Two identifiable sets are equivalent when they predict the same: their columns
# must span the same space. So compare ranks, not name lists: each set's columns
# are independent, and putting both together adds no new direction.

# %%
jac_stacked = stacked_jacobian(em, "position", n_poses=200, seed=1)  # (600, 42)
scaled = jac_stacked / column_scales(jac_stacked)


def rank(cols):
    return np.linalg.matrix_rank(scaled[:, sorted(cols)])


print("rank of all 42 columns:          ", rank(range(em.n_parameters)))
print("rank of the rules' columns:      ", rank(by_rules.indices))
print("rank of the rank test's columns: ", rank(by_rank.indices))
print("rank of both together:           ", rank(set(by_rules.indices) | set(by_rank.indices)))
assert (rank(range(em.n_parameters)) == rank(by_rules.indices) == rank(by_rank.indices)
        == rank(set(by_rules.indices) | set(by_rank.indices)) == 25)

# %% [markdown]
# **The singular values** of the column-scaled stacked Jacobian show the count
# directly: a rotation column carries a lever in mm, so each column is divided by
# its norm first (a zero column stays zero), then the singular values drop from
# order 1 to round-off at the rank. Three measurement setups of the TA-40:
#
# * position, tool point on the joint-6 axis (the bundled model, $d_6$ along $z_5$);
# * full pose (position and orientation of the tool frame);
# * position of a target mounted **off** the axis
#   (`ta40_pin.ta40_from_dh(tool_offset=pinocchio.SE3(...))`, offset in metres).

# %%
offset_m = np.array([0.06, -0.04, 0.05])
em_off_axis = ErrorModel(ta40_pin.ta40_from_dh(tool_offset=pin.SE3(np.eye(3), offset_m)))
setups = {
    "position, point on the last axis": (em, "position"),
    "full pose": (em, "pose"),
    f"position, target offset {offset_m * 1e3} mm": (em_off_axis, "position"),
}
n_revolute = em.joint_types.count("revolute")
n_prismatic = em.joint_types.count("prismatic")
classical = {
    "position, point on the last axis": 4 * n_revolute + 2 * n_prismatic + 3 - 2,
    "full pose": 4 * n_revolute + 2 * n_prismatic + 6,
}
classical[f"position, target offset {offset_m * 1e3} mm"] = 4 * n_revolute + 2 * n_prismatic + 3

fig, ax = plt.subplots(figsize=(8, 4.5))
print(f"{'setup':<44} {'rules':>5} {'rank':>5} {'classical':>9} {'gap':>9}")
for (label, (model, measurement)), marker in zip(setups.items(), "os^"):
    jac_setup = stacked_jacobian(model, measurement, n_poses=200, seed=1)
    s = np.linalg.svd(jac_setup / column_scales(jac_setup), compute_uv=False)
    rules = analytical_elimination(model, measurement).count
    numeric = numerical_elimination(model, measurement).count
    gap = s[numeric - 1] / s[numeric] if s[numeric] > 0 else np.inf
    print(f"{label:<44} {rules:>5} {numeric:>5} {classical[label]:>9} {gap:9.1e}")
    assert rules == numeric == classical[label] and gap > 1e8, label
    ax.semilogy(np.arange(1, len(s) + 1), np.maximum(s, 1e-18), marker, ms=4,
                label=f"{label}: rank {numeric}")
    ax.axvline(numeric + 0.5, color=ax.lines[-1].get_color(), lw=0.8, ls=":")
ax.set_xlabel("index of the singular value")
ax.set_ylabel("singular value (column-scaled J)")
ax.set_title("TA-40: 200 random poses (values below 1e-18 drawn at 1e-18)")
ax.legend(fontsize=8)
plt.show()
print(f"classical counts: full pose 4R + 2P + 6; a point 4R + 2P + 3, 2 fewer on "
      f"the last axis (R = {n_revolute}, P = {n_prismatic})")

# %% [markdown]
# `gap` is the ratio of the last kept singular value to the first dropped one: many
# orders of magnitude, so the rank is not a matter of tolerance. The off-axis target
# restores the two tilts of frame 5 (rule 3 no longer applies); a full-pose
# measurement restores those and the three tool rotations.
#
# In the full-pose case two kept singular values sit well below the others. Their
# directions are rule 3's: a tilt of frame 5 against a sideways translation, which a
# full-pose measurement tells apart only through its orientation rows. Those rows
# are in rad and the position rows in mm, so unweighted they count a thousand times
# less; weighting the rows by the instrument's accuracy would move these two values,
# not the rank.

# %%
jac_pose = stacked_jacobian(em, "pose", n_poses=200, seed=1)
_, s_pose, vt_pose = np.linalg.svd(jac_pose / column_scales(jac_pose), full_matrices=False)
n_pose = analytical_elimination(em, "pose").count
for i in (n_pose - 2, n_pose - 1):
    leading = np.argsort(-np.abs(vt_pose[i]))[:3]
    print(f"singular value {i + 1}: {s_pose[i]:.1e}, direction mostly",
          ", ".join(f"{vt_pose[i, j]:+.2f} {em.names[j]}" for j in leading))
print(f"(the largest is {s_pose[0]:.2f}; the first dropped one {s_pose[n_pose]:.1e})")
print(f"the kept one before them: {s_pose[n_pose - 3]:.1e}")
assert s_pose[n_pose - 1] > 1e6 * s_pose[n_pose], "kept: far above the dropped ones"
assert s_pose[n_pose - 2] < s_pose[n_pose - 3] / 10, "well below the other kept ones"
for i in (n_pose - 2, n_pose - 1):
    rule3 = {"frame5.trans_x", "frame5.rot_y", "frame5.rot_x", "frame5.trans_y"}
    assert em.names[int(np.argmax(np.abs(vt_pose[i])))] in rule3

# %% [markdown]
# ## 3. A simulated calibration
#
# `simulate` builds a complete synthetic experiment: a *true* arm with **all** 42
# errors drawn at random (normal, with the standard deviations given below, so the
# true arm is a physical one, not one built inside the identifiable set), a laser
# tracker 2-3 m away and turned at random, calibration and held-out poses uniform
# over the joint limits, and isotropic measurement noise.

# %%
noise_mm = 0.05
experiment = simulate(
    em, n_poses=100, n_heldout=100, noise_mm=noise_mm, seed=7,
    translation_mm=1.0, rotation_deg=0.2, distance_m=(2.0, 3.0),  # the defaults
)
q_cal, measured_cal = experiment.calibration.q_rad, experiment.calibration.positions_mm
q_val, measured_val = experiment.heldout.q_rad, experiment.heldout.positions_mm
instrument = experiment.instrument
print(f"{len(q_cal)} calibration poses, {len(q_val)} held-out poses, noise {noise_mm} mm")
print(f"tracker {np.linalg.norm(instrument.translation_mm) / 1e3:.2f} m from the base, "
      f"turned by {np.degrees(np.linalg.norm(pin.log3(instrument.rotation))):.0f} deg")
is_translation = np.array([".trans" in name for name in em.names])
true_x = experiment.true_x
print(f"true errors: translations up to {np.abs(true_x[is_translation]).max():.2f} mm, "
      f"rotations up to {np.degrees(np.abs(true_x[~is_translation]).max()):.2f} deg")

# %% [markdown]
# `calibrate(em, q, measured)` then:
#
# 1. **registers** the tracker frame: the best-fit rigid transform (Kabsch) from the
#    nominal model's tool positions onto the measured ones. The tracker is metres
#    away and turned any way; after this, what remains of the base error is small;
# 2. runs **Levenberg-Marquardt** on the identifiable parameters only (by default the
#    rules' set of section 2), with the exact error transforms and the exact
#    Jacobian, columns scaled;
# 3. estimates the noise $\hat\sigma^2 = \mathrm{RSS} / (3N - p)$ and the parameter
#    covariance $\hat\sigma^2 (J^T J)^{-1}$ at the solution.
#
# The result is a frozen record (`CalibrationResult`).

# %%
result = calibrate(em, q_cal, measured_cal)
print(f"converged:              {result.converged} ({result.message})")
print(f"iterations:             {result.iterations}")
print(f"identified parameters:  {result.identifiable.count} ({result.identifiable.method} set)")
print(f"RMS residual:           {result.rms_residual_mm:.4f} mm  (max {result.max_residual_mm:.4f} mm)")
print(f"sigma (estimated noise): {result.sigma_mm:.4f} mm per coordinate (true: {noise_mm})")
print(f"condition number:       {result.condition_number:.1f} (column-scaled J)")

# sigma^2 = RSS / (3N - p): for normal noise RSS / sigma_true^2 is chi2 with 3N - p degrees
# of freedom, so sigma / sigma_true lies in the square root of its 99.9% band.
dof = 3 * len(q_cal) - result.identifiable.count
sigma_low, sigma_high = np.sqrt(stats.chi2.ppf([0.0005, 0.9995], dof) / dof)
print(f"sigma / true sigma = {result.sigma_mm / noise_mm:.3f}; 99.9% band for {dof} degrees "
      f"of freedom: {sigma_low:.3f} .. {sigma_high:.3f}")
assert result.converged and result.identifiable.count == by_rules.count == 25
assert sigma_low < result.sigma_mm / noise_mm < sigma_high


# %% [markdown]
# **Estimates against the truth.** The raw numbers cannot be compared one for one:
# every eliminated error of the true arm has been absorbed by kept ones (section 2),
# and the base error by the registration. What *can* be compared is the true arm
# expressed in the identifiable set: the kept parameters that, with the same
# registration, reproduce the noise-free positions of the calibration poses best.
# The few lines below compute it by Gauss-Newton on `ErrorModel.evaluate`
# (`calibrate` itself takes no registration to hold fixed). The residual of that fit
# is not zero: rule 3 holds to first order only, and the true tool point is off the
# axis by its own errors.
#
# The estimate minus that equivalent, divided by the estimated standard deviation,
# should then look like a standard normal sample: each $z$ is $N(0, 1)$, but they
# are correlated (the covariance is not diagonal), so the band for their RMS comes
# from the eigenvalues of their correlation matrix (`chi2_band`, defined at the top:
# Satterthwaite's effective degrees of freedom). The largest of 25 independent
# $|z|$ exceeds 4 with probability $25 \times 6.3 \cdot 10^{-5} = 0.16\%$.

# %%
def equivalent_in_identifiable_set(result, q_rad, exact_mm, iterations=20):
    "Kept parameters that best reproduce exact_mm, with result's registration held fixed."
    model, kept = result.error_model, list(result.identifiable.indices)
    rotation = result.registration.rotation
    x = result.x.copy()
    for _ in range(iterations):
        positions, jac = model.evaluate(x, q_rad)
        residual = (result.registration.apply(positions) - exact_mm).ravel()
        jac_kept = np.einsum("ij,njp->nip", rotation, jac[:, :, kept]).reshape(-1, len(kept))
        step, *_ = np.linalg.lstsq(jac_kept, -residual, rcond=None)
        x[kept] += step
        if np.abs(step).max() < 1e-12:
            break
    fit_rms = rms(result.registration.apply(model.positions_mm(x, q_rad)) - exact_mm)
    return x, fit_rms


exact_cal = instrument.apply(em.positions_mm(experiment.true_x, q_cal))
x_equivalent, fit_rms = equivalent_in_identifiable_set(result, q_cal, exact_cal)
print(f"true arm within the identifiable set: fit RMS {fit_rms * 1e3:.1f} um "
      "(the first-order part of rule 3)\n")

print("translations in mm, rotations in mrad")
print(f"{'parameter':<16} {'unit':<4} {'true (raw)':>10} {'true equiv.':>11} "
      f"{'estimate':>10} {'std':>8} {'z':>6}")
z_scores = []
for (name, (value, std)), i in zip(result.estimates.items(), result.identifiable.indices):
    z = (value - x_equivalent[i]) / std
    z_scores.append(z)
    scale, shown = (1.0, "mm") if unit(name) == "mm" else (1e3, "mrad")
    print(f"{name:<16} {shown:<4} {experiment.true_x[i] * scale:10.4f} "
          f"{x_equivalent[i] * scale:11.4f} {value * scale:10.4f} {std * scale:8.4f} {z:6.2f}")
z_scores = np.array(z_scores)
print(f"\nz = (estimate - true equivalent) / std: RMS {rms(z_scores):.2f}, "
      f"largest |z| {np.abs(z_scores).max():.2f} over {len(z_scores)} parameters")

correlation = result.covariance / np.outer(result.std, result.std)
z_low, z_high, z_nu = chi2_band(np.linalg.eigvalsh(correlation))
print(f"99.9% band for the RMS of z: {np.sqrt(z_low):.2f} .. {np.sqrt(z_high):.2f} "
      f"({z_nu:.1f} effective degrees of freedom)")
assert np.sqrt(z_low) < rms(z_scores) < np.sqrt(z_high)
assert np.abs(z_scores).max() < 4.0
assert fit_rms < 0.01  # mm: the first-order part of rule 3 is micrometres

# %% [markdown]
# Parameters far from their raw true value are the ones that absorbed something: an
# eliminated error (section 2), or, for frame 0, the registration. The registration
# is the best rigid fit of the *nominal* arm, so it has taken the base error and
# whatever part of the other errors a rigid motion of the whole arm can mimic; it
# is not the true tracker placement, and frame 0's estimates are relative to it.

# %%
turn = pin.log3(result.registration.rotation.T @ instrument.rotation)
shift_mm = result.registration.translation_mm - instrument.translation_mm
print(f"registration vs true tracker placement: {np.degrees(np.linalg.norm(turn)):.3f} deg, "
      f"{np.linalg.norm(shift_mm):.2f} mm")
print(f"true frame0 error: {np.degrees(np.linalg.norm(experiment.true_x[3:6])):.3f} deg, "
      f"{np.linalg.norm(experiment.true_x[:3]):.2f} mm")

# %% [markdown]
# **Accuracy on held-out poses** is what matters. Three numbers per model, from the
# 100 poses not used for calibration:
#
# * *before*: the nominal model, best-fit registered on the held-out data themselves
#   (`register_points`), which is the best the uncalibrated arm can do;
# * *after*: `result.predict_mm(q)`, the calibrated arm in the tracker frame, against
#   the noisy measurements (this includes the measurement noise,
#   $\sqrt{3}\,\sigma$ RMS per pose) and against the noise-free truth;
# * the **Cramer-Rao** prediction $\sqrt{\mathrm{mean}_v\,\sigma^2\,
#   \mathrm{tr}(J_v (J^T J)^{-1} J_v^T)}$ of the error against the truth
#   (`result.predicted_rms_mm(q, sigma_mm=...)`): least squares on the right model
#   should reach it.
#
# **How close is close.** The Cramer-Rao number is an expectation, and its band is
# *not* set by the 100 held-out poses. All of them see one and the same estimation
# error $\delta x \sim N(0, C)$, so the squared error against the truth,
# $\sum_v \lVert J_v \delta x \rVert^2$, is a sum of 25 $\chi^2_1$ terms weighted by the
# eigenvalues of $C^{1/2} (\sum_v J_v^T J_v) C^{1/2}$; their effective number of degrees
# of freedom $\nu$ (a little under the 25 parameters) sets the band, and more held-out
# poses only pin the weights down. Against the *measurements* the held-out noise adds
# $3 \times 100 = 300$ independent coordinates, so that band is set by the number of
# held-out poses (a standard deviation of about $1/\sqrt{2 \cdot 300}$ = 4% on the
# RMS). Both bands below are central 99.9% intervals computed with `chi2_band`.

# %%
nominal_val = em.positions_mm(x_zero, q_val)
before_mm = register_points(nominal_val, measured_val).apply(nominal_val)
after_mm = result.predict_mm(q_val)
truth_val = experiment.heldout_true_mm
print(f"{'held-out RMS (mm)':<46} {'vs measured':>12} {'vs truth':>10}")
print(f"{'before: nominal, registered on these poses':<46} {rms(before_mm - measured_val):12.4f} "
      f"{rms(before_mm - truth_val):10.4f}")
print(f"{'after: calibrated (result.predict_mm)':<46} {rms(after_mm - measured_val):12.4f} "
      f"{rms(after_mm - truth_val):10.4f}")
print(f"{'noise alone: sqrt(3) sigma':<46} {np.sqrt(3) * noise_mm:12.4f}")
print(f"{'Cramer-Rao prediction, sigma = 0.05 mm':<46} {'':>12} "
      f"{result.predicted_rms_mm(q_val, sigma_mm=noise_mm):10.4f}")
print(f"{'Cramer-Rao prediction, estimated sigma':<46} {'':>12} "
      f"{result.predicted_rms_mm(q_val):10.4f}")

cov_true = result.covariance * (noise_mm / result.sigma_mm) ** 2  # C at the true sigma
kept = list(result.identifiable.indices)
jac_val = em.jacobian(result.x, q_val)[:, :, kept].reshape(-1, len(kept))  # (3 N_v, 25)
root = np.linalg.cholesky(cov_true)
weights = np.linalg.eigvalsh(root.T @ jac_val.T @ jac_val @ root)  # sum = N_v x CR^2
cramer_rao = result.predicted_rms_mm(q_val, sigma_mm=noise_mm)
ratio_truth = rms(after_mm - truth_val) / cramer_rao
truth_low, truth_high, truth_nu = chi2_band(weights)
n_noise = jac_val.shape[0] - len(weights)
measured_weights = np.concatenate([weights + noise_mm**2, np.full(n_noise, noise_mm**2)])
expected_measured = np.sqrt(cramer_rao**2 + 3 * noise_mm**2)
ratio_measured = rms(after_mm - measured_val) / expected_measured
measured_low, measured_high, measured_nu = chi2_band(measured_weights)
print(f"\nvs truth / Cramer-Rao:  {ratio_truth:.3f}; 99.9% band {np.sqrt(truth_low):.3f} .. "
      f"{np.sqrt(truth_high):.3f} (nu = {truth_nu:.1f})")
print(f"vs measured / sqrt(CR^2 + 3 sigma^2): {ratio_measured:.3f}; 99.9% band "
      f"{np.sqrt(measured_low):.3f} .. {np.sqrt(measured_high):.3f} (nu = {measured_nu:.0f})")
assert np.sqrt(truth_low) < ratio_truth < np.sqrt(truth_high) and truth_nu < len(kept)
assert np.sqrt(measured_low) < ratio_measured < np.sqrt(measured_high)
assert np.isclose(np.sqrt(weights.sum() / len(q_val)), cramer_rao)  # the same C and J

# %%
fig, (ax_before, ax_after) = plt.subplots(1, 2, figsize=(11, 4), layout="constrained")
ax_before.hist(np.linalg.norm(before_mm - measured_val, axis=1), bins=25, color="tab:red")
ax_before.set_title("before: nominal model, registered")
ax_before.set_xlabel("held-out error per pose (mm)")
ax_before.set_ylabel("poses")
bins = np.linspace(0, np.linalg.norm(after_mm - measured_val, axis=1).max() * 1.05, 25)
ax_after.hist(np.linalg.norm(after_mm - measured_val, axis=1), bins=bins, alpha=0.7,
              label="vs measured (with noise)")
ax_after.hist(np.linalg.norm(after_mm - truth_val, axis=1), bins=bins, alpha=0.7,
              label="vs noise-free truth")
ax_after.set_title("after calibration")
ax_after.set_xlabel("held-out error per pose (mm)")
ax_after.legend()
fig.suptitle(f"simulated TA-40, {len(q_cal)} calibration poses, {noise_mm} mm noise")
plt.show()

# %% [markdown]
# ## 4. Real data: a UR5 and a laser tracker
#
# `data/ur5_gts3800/` holds a real UR5 measured with a GTS3800 laser tracker
# (MIT licence; see its README): `calib.csv` and `valid.csv`, the dataset's grid
# poses split in two, and `test.csv`, its own random test poses; joint angles in
# rad, reflector centre in mm.
# `robot.urdf` is the nominal UR5 with a link `tool` at the reflector.
#
# The same three steps as the command line (`identification.workflow`):
# `load_robot` (URDF and tool frame), `read_measurements` (CSV, checked row by row),
# `calibrate_measurements` (input checks, the rules' identifiable set, then a robust
# fit that leaves out gross outliers, then `calibrate` on the inliers).

# %%
data_dir = Path("../data/ur5_gts3800")
ur5 = load_robot(data_dir / "robot.urdf")
calib = read_measurements(data_dir / "calib.csv", 6)
valid = read_measurements(data_dir / "valid.csv", 6)
test = read_measurements(data_dir / "test.csv", 6)
ur5_calibration = calibrate_measurements(ur5, calib, model="geometric")
ur5_result = ur5_calibration.result
ur5_em = ur5_result.error_model
print(f"outliers left out: {[(o.row, round(o.distance_mm, 3)) for o in ur5_calibration.outliers]}"
      f" (threshold {ur5_calibration.threshold_mm:.3f} mm)")
print(f"UR5 chain: {ur5_em.joint_names}, tool frame {ur5.tool_frame!r}")
print(f"{len(calib)} calibration poses; {ur5_result.identifiable.count} identifiable parameters")
print("rule 3 applies:", next(e.rule for e in ur5_result.identifiable.eliminated
                              if e.parameter == f"frame{ur5_em.n_joints - 1}.rot_x"))
print(f"\nconverged {ur5_result.converged} after {ur5_result.iterations} iterations; "
      f"RMS residual {ur5_result.rms_residual_mm:.4f} mm, sigma {ur5_result.sigma_mm:.4f} mm, "
      f"condition number {ur5_result.condition_number:.1f}")
assert ur5_result.converged and ur5_result.identifiable.count == 25 and len(calib) == 500
assert "axis" in next(e.rule for e in ur5_result.identifiable.eliminated if e.parameter == "frame5.rot_x")

# %% [markdown]
# Held-out accuracy, before (nominal model registered on the held-out data) and after
# (calibrated model, no fitting on the held-out data): on `valid.csv` the RMS falls
# from 0.94 mm to 0.11 mm, an eighth. A real arm has errors no geometric model
# captures (compliance under its own weight, gear backlash), so the floor here is not
# the tracker's noise: the parameters' own uncertainty (Cramer-Rao) explains less
# than a fifth of what remains.

# %%
def before_after(data):
    nominal = ur5_em.positions_mm(np.zeros(ur5_em.n_parameters), data.q_rad)
    before = register_points(nominal, data.positions_mm).apply(nominal)
    return (np.linalg.norm(before - data.positions_mm, axis=1),
            np.linalg.norm(ur5_result.predict_mm(data.q_rad) - data.positions_mm, axis=1))


print(f"{'UR5 held-out':<24} {'poses':>5} {'before RMS':>11} {'after RMS':>10} {'after max':>10}  (mm)")
errors_by_set = {}
for name, data in [("valid.csv", valid), ("test.csv", test)]:
    before, after = before_after(data)
    errors_by_set[name] = (before, after)
    print(f"{name:<24} {len(data):>5} {rms(before):11.4f} "
          f"{rms(after):10.4f} {after.max():10.4f}")
print(f"{'calib.csv (residual)':<24} {len(calib):>5} {'':>11} {ur5_result.rms_residual_mm:10.4f} "
      f"{ur5_result.max_residual_mm:10.4f}")
print("\nCramer-Rao prediction on valid.csv with the estimated sigma:",
      f"{ur5_result.predicted_rms_mm(valid.q_rad):.4f} mm (parameter noise only)")

ur5_rms = {name: (rms(b), rms(a)) for name, (b, a) in errors_by_set.items()}
assert (round(ur5_rms["valid.csv"][0], 2), round(ur5_rms["valid.csv"][1], 2)) == (0.94, 0.11)
assert 7.5 < ur5_rms["valid.csv"][0] / ur5_rms["valid.csv"][1] < 9, "an eighth"
assert all(after_rms < before_rms / 5 for before_rms, after_rms in ur5_rms.values())
assert ur5_result.predicted_rms_mm(valid.q_rad) < ur5_rms["valid.csv"][1] / 5

fig, ax = plt.subplots(figsize=(7, 4))
before, after = errors_by_set["valid.csv"]
bins = np.linspace(0, before.max() * 1.05, 40)
ax.hist(before, bins=bins, alpha=0.7, label="before: nominal, registered")
ax.hist(after, bins=bins, alpha=0.7, label="after calibration")
ax.set_xlabel("held-out error per pose (mm)")
ax.set_ylabel("poses")
ax.set_title(f"real UR5, valid.csv ({len(valid)} poses)")
ax.legend()
plt.show()

# %% [markdown]
# **Against a plain fit.** Is 0.11 mm what the data allow, or did the identifiable
# set, the solver or the outlier test cost accuracy? The reference is what a user
# would otherwise run: `identification.reference.plain_fit`, scipy's
# `least_squares` (`x_scale="jac"`) on the complete redundant model (all 42 errors,
# no elimination) and every row, after the same Kabsch registration. Its damped steps
# wander along the redundant directions, so scipy takes seconds even on a few poses
# (its evaluation count is printed below), and the comparison is made on every 10th
# row of `calib.csv` (50 poses, as `benchmarks/bench_hard_cases.py` does): both fits
# on the same rows, judged on all of `valid.csv`. The default pipeline must be within
# 1.01x of the plain fit's held-out RMS.

# %%
every_10th = MeasurementSet(calib.q_rad[::10], calib.positions_mm[::10])
default_50 = calibrate_measurements(ur5, every_10th, model="geometric").result
plain_50 = plain_fit(ErrorModel(ur5), every_10th.q_rad, every_10th.positions_mm)
held_out_50 = {
    "calibrate_measurements (default)": rms(default_50.predict_mm(valid.q_rad) - valid.positions_mm),
    "plain_fit (scipy, complete model)": rms(plain_50.predict_mm(valid.q_rad) - valid.positions_mm),
}
print(f"{len(every_10th)} calibration poses; held-out RMS on valid.csv ({len(valid)} poses):")
for name, value in held_out_50.items():
    print(f"  {name:<36} {value:.4f} mm")
ratio_50 = held_out_50["calibrate_measurements (default)"] / held_out_50["plain_fit (scipy, complete model)"]
print(f"ratio {ratio_50:.4f} ({plain_50.evaluations} evaluations for scipy, converged {plain_50.converged})")
assert plain_50.converged and ratio_50 < 1.01

# %% [markdown]
# The largest identified errors, with their standard deviations (translations in mm,
# rotations in mrad; ranked with 1 mrad counted as 1 mm, a rotation's effect at 1 m):

# %%
largest = sorted(ur5_result.estimates.items(),
                 key=lambda item: -abs(item[1][0]) * (1.0 if unit(item[0]) == "mm" else 1e3))
for name, (value, std) in largest[:8]:
    scale, shown = (1.0, "mm") if unit(name) == "mm" else (1e3, "mrad")
    print(f"  {name:<16} {value * scale:+9.4f} +- {std * scale:.4f} {shown}")

# %% [markdown]
# **The calibrated URDF.** `write_calibration(out, robot, calibration)` writes, all
# or nothing, `calibrated.urdf` (the robot's own URDF with the identified errors
# folded into its joint origins and a new root link `instrument`, the tracker frame),
# `nominal.urdf` and `report.json`. A controller needs nothing from this project to
# use it: plain `pinocchio.buildModelFromUrdf` loads it, and its forward kinematics
# reproduce the calibrated predictions.

# %%
with tempfile.TemporaryDirectory() as tmp:
    out = write_calibration(Path(tmp) / "ur5_calibrated", ur5, ur5_calibration)
    print("written:", sorted(p.name for p in out.iterdir()))
    model = pin.buildModelFromUrdf(str(out / "calibrated.urdf"))
    data = model.createData()
    tool_id = model.getFrameId(ur5.tool_frame)
    q_index = [model.joints[model.getJointId(name)].idx_q for name in ur5_em.joint_names]
    fk_mm = []
    for q_chain in valid.q_rad:
        q_full = pin.neutral(model)
        q_full[q_index] = q_chain
        pin.framesForwardKinematics(model, data, q_full)
        fk_mm.append(data.oMf[tool_id].translation * 1e3)
    fk_mm = np.array(fk_mm)
    print("plain Pinocchio on calibrated.urdf vs result.predict_mm, max gap:",
          f"{np.abs(fk_mm - ur5_result.predict_mm(valid.q_rad)).max():.1e} mm")
    print(f"held-out RMS from the written URDF: {rms(fk_mm - valid.positions_mm):.4f} mm")
    check = validate(out / "calibrated.urdf", valid, ur5)
    print(f"identification.validate: before {check.before['rms_mm']:.4f} mm, "
          f"after {check.after['rms_mm']:.4f} mm RMS over {check.n_poses} poses")
    SCENES.mkdir(exist_ok=True)  # what `ta40-calib view DIR --no-serve` writes, elsewhere
    scene = write_scene_html(out, SCENES / "02_ur5_calibration.html")
assert np.abs(fk_mm - ur5_result.predict_mm(valid.q_rad)).max() < 1e-9
assert np.isclose(check.after["rms_mm"], rms(fk_mm - valid.positions_mm))
assert np.isclose(check.before["rms_mm"], ur5_rms["valid.csv"][0])

# %% [markdown]
# **The calibration in 3D.** The scene that `ta40-calib view` shows is written to
# `scenes/02_ur5_calibration.html`, a page that opens in any browser without a server
# (it embeds three.js and the UR5's meshes, a few MB, so it is not stored in the
# notebook): the calibrated UR5, the nominal one placed by the registration
# (translucent), the measured points, the calibrated predictions and the residuals
# between them drawn magnified (the legend gives the factor), in the tracker's frame
# (the triad). Controls > Animations > play steps through the measured poses. Run in
# Jupyter, the cell below shows it inline; under it, the same points and residuals as
# a static figure.

# %%
show_scene(scene.path)
measured_cal_mm, residuals_mm = calib.positions_mm, ur5_result.residuals_mm
tips_mm = measured_cal_mm - residuals_mm + scene.scene.residual_scale * residuals_mm
fig = plt.figure(figsize=(8, 6))
ax = fig.add_subplot(projection="3d")
ax.scatter(*measured_cal_mm.T, s=3, c="k", label=f"measured ({len(calib)} poses)")
ax.add_collection3d(Line3DCollection(np.stack([measured_cal_mm - residuals_mm, tips_mm], axis=1),
                                     colors="tab:red", linewidths=0.8,
                                     label=f"residuals x{scene.scene.residual_scale:g}"))
ax.set_box_aspect(np.ptp(np.vstack([measured_cal_mm, tips_mm]), axis=0))
ax.set_xlabel("x (mm)")
ax.set_ylabel("y (mm)")
ax.set_zlabel("z (mm)")
ax.set_title(f"real UR5, calib.csv in the tracker frame: RMS residual {ur5_result.rms_residual_mm:.3f} mm")
ax.legend(loc="upper left")
plt.show()
assert scene.scene.n_poses == len(calib)

# %% [markdown]
# **The report, from memory.** `ta40-calib report DIR` draws a calibration directory; in
# Python the calibration's record is enough, and nothing but the report is written.
# `CalibrationRecord.from_calibration` holds every number of report.json, the per-pose
# table of poses.csv and both URDFs (the written directory above is gone: its temporary
# folder was removed). The page, with the scene above embedded, is
# `scenes/02_ur5_report/report.html` (not committed either).

# %%
ur5_record = CalibrationRecord.from_calibration(ur5, ur5_calibration)
page = write_report(ur5_record, SCENES / "02_ur5_report", force=True, scene=scene.path)
print(f"report written to notebooks/{page.as_posix()}: {ur5_record.n_poses} poses, "
      f"{len(ur5_record.identifiable)} identifiable parameters, RMS residual "
      f"{ur5_record.residuals.rms_mm:.4f} mm, held-out RMS "
      f"{validate(ur5_record, valid).after['rms_mm']:.4f} mm")
assert ur5_record.residuals.rms_mm == ur5_result.rms_residual_mm and len(ur5_record.identifiable) == 25
from_record = validate(ur5_record, valid)  # the record's model.json validates as the written URDF did
assert from_record.before == check.before
assert all(abs(from_record.after[k] - check.after[k]) < 1e-9 for k in check.after)  # round-off apart

# %% [markdown]
# ## Where things are
#
# * `identification/error_model.py`: `ErrorModel`, the exact model and its Jacobian;
# * `identification/redundancy.py`: the rules, the rank test, `stacked_jacobian`;
# * `identification/estimation.py`: registration, `calibrate`, `CalibrationResult`;
# * `identification/simulation.py`: synthetic experiments;
# * `identification/data.py`, `workflow.py`, `urdf_export.py`: CSV files, the steps
#   the command line runs, the calibrated URDF;
# * `identification/record.py`, `validation.py`, `report/`: the calibration record and
#   its report.json, held-out validation, the HTML report;
# * `ta40_pin/verify.py` and `ta40_pin/appendix_a.py`: Appendix A (notebook 01).
