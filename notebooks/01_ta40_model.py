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
# # 01 The TA-40 model
#
# A walkthrough of the robot model that the calibration is built on:
#
# 1. the **DH table** of the TA-40 and how its twists were recovered from Appendix A;
# 2. the **URDF** and **Pinocchio**: forward kinematics and Jacobians;
# 3. a **3D plot** of the arm at a few configurations;
# 4. a **perturbed arm** (DH offsets and generalized errors) and how far its tool moves;
# 5. the **verification** of every closed form printed in Appendix A against Pinocchio.
#
# Units: the DH table and Appendix A are in millimetres, Pinocchio and the URDF in
# metres. Names say which (`_mm`, `_m`, `_rad`); the conversion is done once, where
# a value crosses that boundary.
#
# Every number the text states is computed here and asserted in the cell that
# computes it, so the notebook fails if a claim stops being true. The source is
# `01_ta40_model.py` (jupytext percent format), paired with `01_ta40_model.ipynb`.

# %%
# %matplotlib inline
# "inline" renders with Agg into the notebook: no display is needed.
import difflib
import math
import os
import re
import textwrap
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import ta40_pin
from identification.metrics import rms
from ta40_pin import TA40_DH, appendix_a
from ta40_pin.verify import TOLERANCE_MM, error_sensitivities, verify
from ta40_pin.viewer import MeshcatServer, show_arm, show_scene_file

np.set_printoptions(precision=4, suppress=True)
SCENES = Path("scenes")  # 3D scenes written by this notebook (not committed; their still pictures are)


def show_scene(path):
    """Say where a scene file is (any viewer shows this), then show it (a still picture,
    which the notebook keeps, and the live scene in a running Jupyter)."""
    print(f"3D scene written to notebooks/{path.as_posix()}: open it in a browser")
    show_scene_file(path)

# %% [markdown]
# ## 1. The DH table
#
# Standard Denavit-Hartenberg: the transform from frame $i-1$ to frame $i$ is
#
# $$A_i = R_z(\theta_i + \theta^{\rm offset}_i)\, T_z(d_i)\, T_x(a_i)\, R_x(\alpha_i)$$
#
# and joint $i$ turns about $z_{i-1}$. The tool point is the origin of frame 6.
# `ta40_pin.TA40_DH` is a frozen value (a `DHTable` of `DHJoint` rows).

# %%
print(f"{'joint':<7} {'a_mm':>6} {'alpha_deg':>9} {'d_mm':>6} {'offset_deg':>10}"
      f"  limits_deg")
for joint in TA40_DH.joints:
    print(
        f"{joint.name:<7} {joint.a_mm:6.0f} {math.degrees(joint.alpha_rad):9.0f} "
        f"{joint.d_mm:6.0f} {math.degrees(joint.theta_offset_rad):10.0f}  "
        f"{math.degrees(joint.lower_rad):5.0f} .. {math.degrees(joint.upper_rad):4.0f}"
    )

# %% [markdown]
# Appendix A prints only the lengths $a_1 = 115$, $a_2 = 753$, $a_3 = 188$,
# $d_4 = 747$, $d_6 = 360$ mm, and the closed-form tool position $X, Y, Z$. The
# twists were read off those expressions (the reasoning is in the docstring of
# `ta40_pin.dh`): for instance $Z$ contains $a_2 s_2$, so $z_1$ is horizontal and
# $\alpha_1 = +90°$. $\alpha_6$ moves no point on the $z_5$ axis, so the appendix
# cannot fix it; it is set to 0. The joint offsets are 0 because the expressions use
# plain $\theta_i$.
#
# `appendix_a.recover_twist_angles` repeats the derivation by brute force: it tries
# every $\alpha_1..\alpha_5 \in \{0, \pm 90°, 180°\}$ ($4^5 = 1024$ tables) and keeps
# those whose tool position equals the printed $X, Y, Z$ to 1e-9 mm at the
# configurations given. Exactly one table survives.

# %%
rng = np.random.default_rng(0)
q_test_rad = rng.uniform(-np.pi, np.pi, size=(50, 6))
matches = appendix_a.recover_twist_angles(q_test_rad)
print(f"{len(matches)} of {4**5} twist tables reproduce the printed X, Y, Z:")
for alphas_rad in matches:
    print("  alpha1..alpha5 =", [round(math.degrees(a)) for a in alphas_rad], "deg")

table_alphas_deg = [round(math.degrees(j.alpha_rad)) for j in TA40_DH.joints]
assert len(matches) == 1, "exactly one twist table survives"
assert [round(math.degrees(a)) for a in matches[0]] == table_alphas_deg[:5] == [90, 0, 90, -90, 90]
assert table_alphas_deg[5] == 0 and all(j.theta_offset_rad == 0 for j in TA40_DH.joints)
assert [j.a_mm for j in TA40_DH.joints[:3]] == [115, 753, 188]
assert (TA40_DH.joints[3].d_mm, TA40_DH.joints[5].d_mm) == (747, 360)

# %% [markdown]
# The joint limits are **not** printed in the appendix: the defaults in
# `ta40_pin/dh.py` are assumptions. `TA40_DH.with_limits(lower_rad, upper_rad)` gives
# a table with other limits.
#
# ## 2. The URDF and Pinocchio
#
# `urdf/ta40.urdf` is generated from the table (`ta40-calib make-urdf`; a test fails
# if it drifts). Every DH frame is a link, so frames `frame0` .. `frame6` exist in
# the model, plus `tool`. `ta40_pin.load_ta40()` returns a `Robot`: an immutable value
# holding the Pinocchio model and the name of the tool frame.

# %%
robot = ta40_pin.load_ta40()
print("source:", Path(os.path.relpath(robot.source)).as_posix())
print("joints:", robot.joint_names)
print("frames:", robot.frame_names)
print("tool frame:", robot.tool_frame)

# %% [markdown]
# Forward kinematics. `tool_positions_m` takes one configuration (shape `(6,)`) or
# many (`(N, 6)`) and returns metres. The appendix's $X, Y, Z$
# (`appendix_a.tool_position_mm`, which takes `(N, 6)`) give the same point in mm.

# %%
q_rad = np.radians([30.0, 20.0, -40.0, 10.0, 50.0, -20.0])
p_m = ta40_pin.tool_positions_m(robot, q_rad)
p_appendix_mm = appendix_a.tool_position_mm(q_rad[None, :])[0]
print("tool, Pinocchio,      mm:", p_m * 1e3)
print("tool, Appendix A XYZ, mm:", p_appendix_mm)
print("difference, mm:", np.abs(p_m * 1e3 - p_appendix_mm).max())
assert np.abs(p_m * 1e3 - p_appendix_mm).max() < TOLERANCE_MM

# %% [markdown]
# Jacobians. `tool_jacobians` returns the tool frame Jacobian in Pinocchio's
# `LOCAL_WORLD_ALIGNED` convention: the tool's origin, the base's axes. Rows 0-2 are
# $\partial p / \partial q$ (m/rad), rows 3-5 the angular part (rad/rad).
# The last column of the position rows is zero: the tool lies on joint 6's axis.
# Below, the position rows are checked against central finite differences and
# against the appendix's 3x6 Jacobian $J$ (mm/rad).

# %%
jac = ta40_pin.tool_jacobians(robot, q_rad)
print("tool Jacobian (rows vx vy vz in m/rad, then wx wy wz):")
print(jac)

step_rad = 1e-6
jac_fd = np.column_stack([
    (ta40_pin.tool_positions_m(robot, q_rad + step_rad * e)
     - ta40_pin.tool_positions_m(robot, q_rad - step_rad * e)) / (2 * step_rad)
    for e in np.eye(6)
])
print("position rows vs finite differences, m/rad:", np.abs(jac[:3] - jac_fd).max())
jac_appendix_mm = appendix_a.jacobian(q_rad[None, :])[0]
print("position rows vs Appendix A J, mm/rad:",
      np.abs(jac[:3] * 1e3 - jac_appendix_mm).max())
assert np.abs(jac[:3, 5]).max() < 1e-12, "the tool lies on joint 6's axis"
assert np.abs(jac[:3] - jac_fd).max() < 1e-8  # central differences: step^2 and round-off
assert np.abs(jac[:3] * 1e3 - jac_appendix_mm).max() < TOLERANCE_MM

# %% [markdown]
# Every function also takes a batch of configurations and stacks the results.
# `frame_placements` gives the 4x4 placement of any frame (default: the tool) in the
# base, translation in metres. `robot.random_configurations(n, seed)` draws
# configurations uniformly within the joint limits.

# %%
q_many_rad = robot.random_configurations(1000, seed=0)
print("positions:         ", ta40_pin.tool_positions_m(robot, q_many_rad).shape)
print("position Jacobians:", ta40_pin.tool_jacobians(robot, q_many_rad, rows=3).shape)
print("frame3 placements: ", ta40_pin.frame_placements(robot, q_many_rad, "frame3").shape)

# %% [markdown]
# ## 3. Drawing the arm
#
# The arm is drawn as the polyline through the origins of `frame0` .. `frame6` (so
# a link with both $d_i$ and $a_i$ shows as one straight segment), with a small triad
# at each frame: $x$ red, $y$ green, $z$ blue. Joint $i$ turns about the blue axis of
# frame $i-1$.

# %%
DH_FRAMES = [f"frame{k}" for k in range(7)]


def frame_poses_mm(robot, q_rad):
    """Placements of frame0..frame6 at one configuration: (7, 4, 4), mm."""
    poses = np.stack([ta40_pin.frame_placements(robot, q_rad, f) for f in DH_FRAMES])
    poses[:, :3, 3] *= 1e3
    return poses


def draw_arm(ax, poses_mm, color="k", triad_mm=150.0, label=None):
    """The polyline through the frame origins and an x/y/z triad at each frame."""
    origins_mm = poses_mm[:, :3, 3]
    ax.plot(*origins_mm.T, "-o", color=color, lw=3, ms=4, label=label)
    for pose in poses_mm:
        for axis, axis_color in zip(range(3), "rgb"):
            segment = np.stack([pose[:3, 3], pose[:3, 3] + triad_mm * pose[:3, axis]])
            ax.plot(*segment.T, color=axis_color, lw=1.5)


def square_axes(ax, half_width_mm=1300.0):
    ax.set_xlim(-half_width_mm, half_width_mm)
    ax.set_ylim(-half_width_mm, half_width_mm)
    ax.set_zlim(-half_width_mm, half_width_mm)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")


# %%
configurations_deg = {
    "zero": [0, 0, 0, 0, 0, 0],
    "upper arm up": [0, 90, 0, 0, 0, 0],
    "working pose": [30, 45, -30, 45, 60, 0],
}
fig = plt.figure(figsize=(15, 5))
for k, (title, q_deg) in enumerate(configurations_deg.items()):
    ax = fig.add_subplot(1, 3, k + 1, projection="3d")
    draw_arm(ax, frame_poses_mm(robot, np.radians(q_deg)))
    square_axes(ax)
    ax.set_title(f"{title}\nq = {q_deg} deg")
fig.tight_layout()
plt.show()

# %% [markdown]
# The same arm in 3D with its URDF's visual geometry, drawn by meshcat
# (`ta40_pin.viewer`): a meshcat server on 127.0.0.1 builds the scene, and its static
# export is written to `scenes/01_ta40_working_pose.html`, a self-contained page that
# opens in any browser without a server. Run in Jupyter, the cell shows it inline:
# drag to turn the view, scroll to zoom. (The page embeds three.js, about 1 MB: it is
# shown from its file rather than stored in the notebook, which a code host would
# not run anyway; a still picture of it, by headless Chromium, is stored instead.)

# %%
with MeshcatServer() as server:
    vis = server.visualizer()
    show_arm(vis, robot, np.radians(configurations_deg["working pose"]))
    scene_html = vis.static_html()
SCENES.mkdir(exist_ok=True)
scene_path = SCENES / "01_ta40_working_pose.html"
scene_path.write_text(scene_html, encoding="utf-8")
show_scene(scene_path)

# %% [markdown]
# At $q = 0$ the upper arm lies along the base's $x$ axis and the forearm and wrist
# hang straight down: the tool is at $(a_1 + a_2 + a_3,\ 0,\ -(d_4 + d_6))$ =
# (1056, 0, -1107) mm.

# %%
p_zero_mm = ta40_pin.tool_positions_m(robot, np.zeros(6)) * 1e3
print("tool at q = 0, mm:", p_zero_mm)
assert np.allclose(p_zero_mm, [115 + 753 + 188, 0, -(747 + 360)], atol=1e-9)

# %% [markdown]
# ## 4. A perturbed arm
#
# A real arm is not its drawing. Two descriptions of the differences are supported,
# and both give a **new** `Robot` (the nominal model is never modified):
#
# * **DH offsets**, `TA40_DH.with_offsets(dtheta_rad, dd_mm, da_mm, dalpha_rad)`:
#   one value per joint added to the table's rows;
# * **generalized errors** (Meggiolaro & Dubowsky 2000), a `(7, 6)` array, one row
#   per frame 0..6: translations $t_x, t_y, t_z$ in mm along the frame's own axes,
#   then small rotations $r_x, r_y, r_z$ in rad about them (`ta40_pin.ERROR_NAMES`).
#   Each row acts as the exact rigid transform $E = (\exp(r), t)$ appended to its
#   frame.
#
# `ta40_pin.ta40_from_dh(table, errors_mm_rad)` writes a URDF with both and loads it.

# %%
table_with_offsets = TA40_DH.with_offsets(
    dtheta_rad=np.radians([0.05, -0.10, 0.0, 0.0, 0.08, 0.0]),  # joint zero offsets
    da_mm=[0.5, -1.0, 0.3, 0.0, 0.0, 0.0],
)
errors_mm_rad = np.zeros((7, 6))
errors_mm_rad[0] = [1.0, -0.5, 0.2, 0.0, 0.0, 1e-3]  # base mounting: 1 mrad about z0
errors_mm_rad[6] = [0.5, 0.5, 2.0, 0.0, 0.0, 0.0]  # tool point off by ~2 mm

arms = {
    "DH offsets only": ta40_pin.ta40_from_dh(table_with_offsets),
    "generalized errors only": ta40_pin.ta40_from_dh(errors_mm_rad=errors_mm_rad),
    "both": ta40_pin.ta40_from_dh(table_with_offsets, errors_mm_rad),
}
p_nominal_mm = ta40_pin.tool_positions_m(robot, q_many_rad) * 1e3
rebuilt_gap_mm = np.abs(ta40_pin.tool_positions_m(ta40_pin.ta40_from_dh(), q_many_rad) * 1e3
                       - p_nominal_mm).max()
print("nominal rebuilt from the table, no errors: max tool difference (mm) =", rebuilt_gap_mm)
assert rebuilt_gap_mm < TOLERANCE_MM
print(f"\ntool displacement over {len(q_many_rad)} random configurations, mm:")
print(f"{'':<24} {'mean':>6} {'rms':>6} {'max':>6}")
displacement_mm = {}
for name, arm in arms.items():
    delta_mm = ta40_pin.tool_positions_m(arm, q_many_rad) * 1e3 - p_nominal_mm
    displacement_mm[name] = np.linalg.norm(delta_mm, axis=1)
    d = displacement_mm[name]
    print(f"{name:<24} {d.mean():6.2f} {rms(d):6.2f} {d.max():6.2f}")

# %%
fig, ax = plt.subplots(figsize=(7, 4))
for name, d in displacement_mm.items():
    ax.hist(d, bins=40, histtype="step", lw=2, label=name)
ax.set_xlabel("tool displacement from nominal (mm)")
ax.set_ylabel("configurations")
ax.set_title(f"{len(q_many_rad)} random configurations")
ax.legend()
plt.show()

# %% [markdown]
# To first order a small error vector $e$ (all 42 errors, frame by frame) moves the
# tool by $\Delta p \approx S(q)\, e$, where the columns of $S$ are the sensitivities
# of the tool point to each error: $R_k \mathbf{e}_i$ for a translation of frame $k$
# and $(R_k \mathbf{e}_i) \times (p - o_k)$ for a rotation. $S$ is the
# **identification Jacobian** that calibration inverts, and the one that Appendix A
# prints in closed form (section 5). `ta40_pin.verify.error_sensitivities` computes
# it from Pinocchio's frame placements; the gap to the exact displacement is second
# order in the errors: halving the errors divides it by 4. Four of the 42 columns are
# zero: the rotations of frame 6 about the tool point, and frame 5's rotation about
# joint 6's axis, on which the tool lies.

# %%
sens = error_sensitivities(robot, q_many_rad)  # (N, 3, 42), mm/mm and mm/rad
print("identification Jacobian from Pinocchio:", sens.shape)
delta_linear_mm = sens @ errors_mm_rad.ravel()
delta_exact_mm = (
    ta40_pin.tool_positions_m(arms["generalized errors only"], q_many_rad) * 1e3
    - p_nominal_mm
)
print("exact displacement, max mm:     ", np.abs(delta_exact_mm).max())
print("first order minus exact, max mm:", np.abs(delta_linear_mm - delta_exact_mm).max())

half_exact_mm = (ta40_pin.tool_positions_m(ta40_pin.ta40_from_dh(errors_mm_rad=errors_mm_rad / 2),
                                           q_many_rad) * 1e3 - p_nominal_mm)
gap_ratio = (np.abs(delta_linear_mm - delta_exact_mm).max()
             / np.abs(delta_linear_mm / 2 - half_exact_mm).max())
zero_columns = [f"frame{i // 6}.{ta40_pin.ERROR_NAMES[i % 6]}"
                for i in np.flatnonzero(np.abs(sens).max(axis=(0, 1)) < 1e-9)]
print(f"halving the errors divides the gap by {gap_ratio:.2f}")
print("columns that are zero at every configuration:", zero_columns)
assert 3.5 < gap_ratio < 4.5, "second order: the gap scales with the square of the errors"
assert zero_columns == ["frame5.rot_z", "frame6.rot_x", "frame6.rot_y", "frame6.rot_z"]

# %% [markdown]
# ## 5. Appendix A checked against Pinocchio
#
# `ta40_pin.verify.verify()` evaluates all 147 scalars printed in Appendix A (the
# tool position $X, Y, Z$, the 3x6 Jacobian $J$, the 3x42 identification Jacobian
# $J_{id}$) at 1000 random configurations and compares each with Pinocchio. An
# entry agrees when its largest difference is below 1e-9 mm. The expressions are
# stored verbatim in `appendix_a.PRINTED`.
#
# The appendix does not say which error each of the 42 columns of $J_{id}$ is, so
# `verify` finds out: each printed column is matched to the Pinocchio sensitivity that
# most of its rows agree with.

# %%
result = verify()  # printed forms, 1000 configurations, seed 0
wrong = result.disagreeing
print(f"{len(result.entries) - len(wrong)} of {len(result.entries)} entries agree "
      f"to {TOLERANCE_MM} mm. The others, with their largest error "
      "(mm/mm or mm/rad):")
for entry in wrong:
    print(f"  {entry.label:<10} {entry.max_abs_error:9.3f}")
print("\nsensitivities vs finite differences of the perturbed model, max gap:",
      f"{result.sensitivity_fd_max_error:.1e}")

assert (result.n_configurations, len(result.entries)) == (1000, 3 + 3 * 6 + 3 * 42) == (1000, 147)
assert len(result.entries) - len(wrong) == 138
assert [e.label for e in wrong] == list(appendix_a.CORRECTED), "the nine entries corrected below"
assert min(e.max_abs_error for e in wrong) > 1.0, "far more than rounding"
assert result.sensitivity_fd_max_error < 1e-4  # central differences of the exact model

# %% [markdown]
# The column map: frame by frame, 6 columns each, in the order
# $t_x, t_y, t_z, r_y, r_z, r_x$ (note: the appendix's rotation order is not
# `ERROR_NAMES`' order). A `*` marks a column whose sensitivity equals another
# error's (for instance $z_0 = y_1$ gives frame 0's $t_z$ and frame 1's $t_y$ the
# same column; four errors move the tool not at all, such as rotations of frame 6
# about its own origin): those are placed by the block order found from the
# unambiguous columns. `rows` is how many of the 3 printed rows agree.

# %%
for frame in range(7):
    cells = [
        f"{m.col:>2} {m.error + ('*' if m.tied else ''):<8} rows={m.rows_agreeing}"
        for m in result.column_map if m.frame == frame
    ]
    print(f"frame {frame}:  " + "   ".join(cells))

appendix_order = ["trans_x", "trans_y", "trans_z", "rot_y", "rot_z", "rot_x"]
assert all([m.error for m in result.column_map if m.frame == frame] == appendix_order
           for frame in range(7))
assert [m.col for m in result.column_map] == list(range(1, 43))


# %% [markdown]
# Nine entries disagree by far more than rounding. Each has a corrected expression
# in `appendix_a.CORRECTED`, derived by hand from the DH frames (entry: what the
# corrected form is; what went wrong in print):
#
# * **Jid(1,4)**: frame 0, $r_y$: row 1 is $Z$; a sign slip in both terms of the
#   $c_5$ part.
# * **Jid(1,12)**: frame 1, $r_x$: row 1 is $s_1 Z$; the same slip.
# * **Jid(1,29), Jid(2,29)**: frame 4, $r_z$: $d_6 (c_5 x_4 - s_5 z_3)$; the $s_4$ term
#   of $x_4$ has the wrong sign.
# * **Jid(1,37), Jid(2,37)**: frame 6, $t_x$: $x_6 = c_6 x_5 + s_6 z_4$;
#   $\cos(\theta_2 + \theta_3)$ printed as $c_2 c_3 + s_2 s_3$.
# * **Jid(1,38), Jid(2,38), Jid(3,38)**: frame 6, $t_y$: $y_6 = -s_6 x_5 + c_6 z_4$;
#   a lost factor $s_6$, the same slip, a sign in row 3.
#
# Below, the printed and corrected expressions of each, and the tokens that differ.

# %%
def tokens(expr):
    return re.findall(r"[A-Za-z]\w*|\d+|\S", expr)


def changed_fragments(printed, corrected):
    """'printed -> corrected' for each run of tokens that differs."""
    a, b = tokens(printed), tokens(corrected)
    opcodes = difflib.SequenceMatcher(a=a, b=b, autojunk=False).get_opcodes()
    return [
        f"{' '.join(a[i1:i2]) or '(nothing)'}  ->  {' '.join(b[j1:j2]) or '(nothing)'}"
        for tag, i1, i2, j1, j2 in opcodes
        if tag != "equal"
    ]


def show(label, expr):
    print(textwrap.fill(expr, 100, initial_indent=f"  {label:<10}",
                        subsequent_indent=" " * 12))


for entry in appendix_a.CORRECTED:
    printed, corrected = appendix_a.PRINTED[entry], appendix_a.CORRECTED[entry]
    print(entry)
    show("printed:", printed)
    show("corrected:", corrected)
    for fragment in changed_fragments(printed, corrected):
        print("    changed:", fragment)
    print()

# %% [markdown]
# With the corrected forms in place of the wrong ones, every entry agrees, and every
# column of $J_{id}$ now matches its error in all three rows.

# %%
fixed = verify(corrected=True, check_fd=False)
print(f"corrected: {len(fixed.entries) - len(fixed.disagreeing)} of "
      f"{len(fixed.entries)} entries agree")
print("every column agrees in all 3 rows:",
      all(m.rows_agreeing == 3 for m in fixed.column_map))
print("the same column map as for the printed forms:",
      [(m.frame, m.error) for m in fixed.column_map]
      == [(m.frame, m.error) for m in result.column_map])

error_printed = {e.label: e.max_abs_error for e in result.entries}
error_corrected = {e.label: e.max_abs_error for e in fixed.entries}
print(f"\n{'entry':<10} {'printed':>10} {'corrected':>10}   largest error")
for label in appendix_a.CORRECTED:
    print(f"{label:<10} {error_printed[label]:10.3g} {error_corrected[label]:10.1e}")

assert len(fixed.entries) == 147 and fixed.disagreeing == []
assert all(m.rows_agreeing == 3 for m in fixed.column_map)
assert [(m.frame, m.error) for m in fixed.column_map] == [(m.frame, m.error) for m in result.column_map]

# %% [markdown]
# Five more entries (J(2,2), J(3,2), J(3,5), Jid(2,11), Jid(2,12)) have one more
# opening than closing parenthesis as printed. They are read with the missing
# parenthesis closed at the end (the only reading that parses) and then agree:
# a repair of the transcription, not of the mathematics.

# %%
print("read with a closing parenthesis added:", ", ".join(appendix_a.TRANSCRIPTION_REPAIRS))
print("all of them agree as read:",
      all(e.agrees for e in result.entries if e.label in appendix_a.TRANSCRIPTION_REPAIRS))
assert list(appendix_a.TRANSCRIPTION_REPAIRS) == ["J(2,2)", "J(3,2)", "J(3,5)", "Jid(2,11)", "Jid(2,12)"]
assert all(e.agrees for e in result.entries if e.label in appendix_a.TRANSCRIPTION_REPAIRS)

# %% [markdown]
# ## Where things are
#
# * `ta40_pin/dh.py`: the DH table; `ta40_pin/urdf_gen.py`: table to URDF;
#   `ta40_pin/robot.py`: `Robot`, `load_ta40`, `ta40_from_dh`;
# * `ta40_pin/kinematics.py`: positions, Jacobians, placements, batched;
# * `ta40_pin/generalized_errors.py`: the 6 errors of a frame as a rigid transform;
# * `ta40_pin/appendix_a.py`: the printed closed forms and their corrections;
#   `ta40_pin/verify.py`: the comparison with Pinocchio (`ta40-calib verify` runs it
#   from the command line).
