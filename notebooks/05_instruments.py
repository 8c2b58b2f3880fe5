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
# # 05 Instruments: one arm, six ways of measuring it
#
# A calibration is only as good as the instrument behind it. This notebook takes the same
# simulated TA-40 (random errors of ~1 mm and 0.2 deg in every generalized error) through
# every instrument the framework reads, each through the one measurement-model contract
# (`identification/measurements/base.py`):
#
# 1. what each instrument can **identify**: the rules against the numerical rank;
# 2. each instrument's **accuracy** on held-out poses against its **Cramer-Rao**
#    prediction, with realistic noise for each;
# 3. the **tracker noise model** (radial and angular noise, weighted least squares), and why
#    it exposes the on-axis rule;
# 4. the **camera**: pixels, and the position accuracy they imply (depth is the weak axis);
# 5. **planes**: no instrument at all, up to a rigid motion and a scale;
# 6. **circle point analysis**: each joint axis from circles, with no model, against the
#    identified axes, and the whole arm from them as the fit's initial estimate.
#
# Units: mm and rad in data; pixels for the camera. Every claim the text makes is asserted
# in the cell that computes it; the run takes well under a minute. The source is
# `05_instruments.py` (jupytext percent format), paired with `05_instruments.ipynb`.

# %%
# %matplotlib inline
import matplotlib.pyplot as plt
import numpy as np
import pinocchio as pin
from scipy import stats

from identification.axes import compare_axes, initial_estimate, joint_circles
from identification.data import MeasurementSet
from identification.estimation import fit_data, register_points, register_similarity
from identification.instruments import (
    CameraIntrinsics,
    CameraMeasurement,
    PlanesMeasurement,
    PointMeasurement,
    PoseMeasurement,
    ReflectorsMeasurement,
    TrackerNoise,
)
from identification.kinematic_errors import ErrorModel
from identification.metrics import rms
from identification.redundancy import analytical_elimination, numerical_elimination
from identification.simulation import (
    circle_configurations,
    simulate,
    simulate_camera,
    simulate_planes,
    simulate_reflectors,
)
from identification.workflow import load_robot

np.set_printoptions(precision=4, suppress=True)
em = ErrorModel(load_robot())
OFFSETS_MM = [[80.0, 0.0, 40.0], [-40.0, 70.0, 40.0], [-40.0, -70.0, 40.0]]
SEEDS, POSES, HELDOUT = range(6), 100, 200


def seen_rms(differences, size=3):
    "RMS over seen readings of the per-reading distance; NaN rows (unseen) left out."
    d = np.asarray(differences).reshape(-1, size)
    return rms(d[np.isfinite(d).all(axis=1)])


def chance_weights(jac, covariance, n_readings):
    """Every held-out reading sees the one estimation error dx ~ N(0, C): the mean squared
    held-out error is sum_i w_i z_i^2 over the eigenvalues w_i of C^1/2 J^T J C^1/2 / M
    (J the held-out rows, M readings), z_i independent N(0, 1) (notebook 03)."""
    values, vectors = np.linalg.eigh(covariance)
    root = vectors * np.sqrt(np.clip(values, 0, None))
    return np.linalg.eigvalsh(root.T @ jac.T @ jac @ root) / n_readings


def band(weights, level=0.999):
    """Central `level` band of the ratio of RMS to its expectation (Satterthwaite)."""
    w = np.concatenate(weights)
    nu = w.sum() ** 2 / (w**2).sum()
    low, high = stats.chi2.ppf([(1 - level) / 2, (1 + level) / 2], nu) / nu
    return float(np.sqrt(low)), float(np.sqrt(high))


def held_out_jacobian(fit, data, rows=None):
    "The fit's Jacobian (arm and instrument) of the held-out readings' seen rows, and their count."
    lin = fit.measurement.linearize(fit.error_model, fit.x, fit.instrument, fit.registration, data,
                                    columns=fit.identifiable.indices)
    jac = np.concatenate([lin.arm_jacobian, lin.instrument_jacobian], axis=2)
    seen = fit.measurement.mask(data)
    rows = list(range(fit.measurement.rows)) if rows is None else rows
    flat = jac[:, rows][seen[:, rows]]
    size = 3 if fit.measurement.position_rows else fit.measurement.reading_size
    return flat, int(seen[:, rows].sum() // size)


# %% [markdown]
# ## 1. What each instrument identifies
#
# The TA-40 has 6 revolute joints and 7 error frames: 42 generalized errors, of which the
# chain's own rule removes 12 (translation along and rotation about each axis move into
# the next frame). Each instrument then removes what it cannot see and adds parameters of
# its own. The numerical rank of the stacked Jacobian (200 random poses; touches for the
# planes; the instrument's own columns projected out) must agree with the rules.

# %%
instruments = {
    "point": PointMeasurement(),
    "pose": PoseMeasurement(),
    "3 reflectors": ReflectorsMeasurement(3),
    "3 planes": PlanesMeasurement((0, 1, 2)),
    "camera, 2 targets": CameraMeasurement(CameraIntrinsics.ideal(), 2),
}
counts = {}
for name, model in instruments.items():
    rules, rank = analytical_elimination(em, model), numerical_elimination(em, model)
    counts[name] = (rules.count, rank.count, len(model.instrument_layout))
    print(f"{name:<18} arm parameters: rules {rules.count:>2}, rank {rank.count:>2};  "
          f"instrument parameters: {len(model.instrument_layout)}")
assert all(r == k for r, k, _ in counts.values())
assert {name: (r, i) for name, (r, _, i) in counts.items()} == {
    "point": (25, 0), "pose": (30, 0), "3 reflectors": (24, 9), "3 planes": (18, 9),
    "camera, 2 targets": (23, 6)}

# %% [markdown]
# * A **point** on the last axis loses that joint's two tilts (rule 4) and the tool's
#   rotations: 25.
# * A **pose** sees everything the chain allows: 30.
# * **Several reflectors** put frame 6's errors into their offsets (estimated, 3 each),
#   and in exchange measure the tool's orientation: the tilts the point lost come back
#   (24 + 9, two more than a point).
# * **Planes** replace the instrument frame (frame 0 and what joint 1's rule moved into
#   frame 1) and measure no length: one length is kept at nominal (18 + 3 per plane).
# * A **camera** measures directions: no length either (23 + 3 per target).
#
# ## 2. Accuracy against the Cramer-Rao prediction
#
# Each instrument with its realistic noise, 100 calibration poses, 200 held-out poses, 6
# seeds. The prediction is each fit's own covariance (arm and instrument parameters
# together, the same weights as the fit), so the ratio of the held-out RMS to it should be
# 1 up to chance.

# %%
def point_case(seed, noise, target=None):
    model_em = em if target is None else ErrorModel(em.robot.with_tool("tool", target, "target"))
    ex = simulate(model_em, POSES, HELDOUT, noise_mm=0.0 if noise else 0.05, seed=seed)
    data, model = ex.calibration, PointMeasurement(noise)
    if noise is not None:
        sample = noise.sample(data.positions_mm, np.random.default_rng([seed, 9]))
        data = MeasurementSet(data.q_rad, data.positions_mm + sample)
    fit, _ = fit_data(model_em, data, model)
    return point_result(model_em, fit, ex)


def point_result(model_em, fit, ex):
    "(held-out RMS, Cramer-Rao RMS, weights of chance) of a tool-point fit."
    jac = model_em.jacobian(fit.x, ex.heldout.q_rad, columns=fit.identifiable.indices)
    jac = jac.reshape(-1, len(fit.std))
    achieved = seen_rms(fit.predict_mm(ex.heldout.q_rad) - ex.heldout_true_mm)
    return achieved, fit.predicted_rms_mm(ex.heldout.q_rad), chance_weights(jac, fit.covariance, HELDOUT)


def pose_case(seed):
    ex = simulate(em, POSES, HELDOUT, noise_mm=0.05, seed=seed, measurement="pose", rotation_noise_deg=0.01)
    fit, _ = fit_data(em, ex.calibration, PoseMeasurement(0.05, np.radians(0.01)))
    return point_result(em, fit, ex)


def reflectors_case(seed):
    ex = simulate_reflectors(em, OFFSETS_MM, POSES, HELDOUT, noise=0.05, seed=seed)
    fit, _ = fit_data(em, ex.calibration)
    jac, n = held_out_jacobian(fit, ex.heldout)
    achieved = seen_rms(fit.predict_observations(ex.heldout) - ex.heldout_true)
    return achieved, fit.predicted_observation_rms(ex.heldout), chance_weights(jac, fit.joint_covariance, n)


OFF_AXIS = ErrorModel(em.robot.with_tool("tool", pin.SE3(np.eye(3), np.array([0.08, 0.0, 0.04])), "target"))


def planes_case(seed):
    "A probe 80 mm off the last axis (section 3 says why: at 0.01 mm the on-axis rule shows)."
    ex = simulate_planes(OFF_AXIS, 3, 34, HELDOUT, noise_mm=0.01, seed=seed)
    fit, _ = fit_data(OFF_AXIS, ex.calibration)
    predicted = fit.predict_mm(ex.heldout.q_rad)
    reg, scale = register_similarity(predicted, ex.heldout_true)
    moved = scale * predicted @ reg.rotation.T + reg.translation_mm
    jac = OFF_AXIS.jacobian(fit.x, ex.heldout.q_rad, columns=fit.identifiable.indices)
    jac = jac.reshape(-1, len(fit.std))
    centred = predicted - predicted.mean(axis=0)
    basis = [np.tile(np.eye(3)[i], HELDOUT) for i in range(3)]
    basis += [np.cross(np.eye(3)[i], centred).ravel() for i in range(3)] + [centred.ravel()]
    g, _ = np.linalg.qr(np.array(basis).T)
    return (seen_rms(moved - ex.heldout_true), fit.predicted_rms_mm(ex.heldout.q_rad, up_to_similarity=True),
            chance_weights(jac - g @ (g.T @ jac), fit.covariance, HELDOUT))


CAMERA = CameraIntrinsics.ideal(1200.0, 1280, 960)
camera_fits = []


def camera_case(seed):
    ex = simulate_camera(em, OFFSETS_MM[:2], CAMERA, POSES, HELDOUT, pixel_noise_px=0.5, seed=seed)
    fit, _ = fit_data(em, ex.calibration, CameraMeasurement(CAMERA, 2, 0.5))
    camera_fits.append((fit, ex))
    jac, n = held_out_jacobian(fit, ex.heldout)
    return (seen_rms(fit.predict_observations(ex.heldout) - ex.heldout_true, size=2),
            fit.predicted_observation_rms(ex.heldout), chance_weights(jac, fit.joint_covariance, n))


cases = {
    "point, 0.05 mm": lambda s: point_case(s, None),
    "pose, 0.05 mm + 0.01 deg": pose_case,
    "3 reflectors, 0.05 mm": reflectors_case,
    "3 planes, 0.01 mm probe": planes_case,
    "camera, 0.5 px (px)": camera_case,
}
runs = {name: [case(seed) for seed in SEEDS] for name, case in cases.items()}
results = {name: np.array([r[:2] for r in run]) for name, run in runs.items()}
ratios = {name: rms(r[:, 0]) / rms(r[:, 1]) for name, r in results.items()}
bands = {name: band([r[2] for r in run]) for name, run in runs.items()}
for name, r in results.items():
    achieved, predicted = rms(r[:, 0]), rms(r[:, 1])
    print(f"{name:<26} held-out {achieved:.4f}, Cramer-Rao {predicted:.4f}, ratio {ratios[name]:.3f} "
          f"(99.9% band of chance {bands[name][0]:.2f}-{bands[name][1]:.2f})")
fig, ax = plt.subplots(figsize=(8, 3.2))
for k, (name, r) in enumerate(results.items()):
    ax.scatter(np.full(len(r), k), r[:, 0] / r[:, 1], color="C0", s=14)
    ax.scatter([k], [ratios[name]], color="C3", marker="_", s=400)
    ax.vlines(k + 0.15, *bands[name], color="C3", lw=1)
ax.axhline(1.0, color="0.5", lw=0.8)
ax.set_xticks(range(len(results)), [n.split(",")[0] for n in results], rotation=0)
ax.set_ylabel("held-out RMS / Cramer-Rao")
ax.set_title("each seed (dots), over seeds (bar) and the 99.9% band of chance (line)")
plt.tight_layout()
assert all(bands[name][0] < ratios[name] < bands[name][1] for name in ratios), (ratios, bands)

# %% [markdown]
# Every instrument reaches its Cramer-Rao level within chance: each ratio over 6 seeds is
# inside the 99.9% band that the estimation error alone gives (every held-out reading
# sees the same error of the fitted parameters, so a few directions dominate and the band
# is wide; the reflectors' ratio on these six seeds is near its low edge, and 0.97 over
# the twelve of `benchmarks/bench_instruments.py`). The planes reach about a hundredth of a
# millimetre with nothing but a probe (up to the rigid motion and scale they cannot see).
#
# ## 3. Weighted least squares: a tracker's noise model
#
# A laser tracker measures range along its beam (0.01 mm here) and two angles (5 urad, so
# the noise across the beam is 0.01-0.015 mm at 2-3 m and grows with range). With
# `--noise-model tracker:radial_mm=0.01,angular_urad=5` every reading is whitened by its
# own covariance; the fit, its Cramer-Rao covariance and the robust test use the same
# weights. The bundled tool point is on the last joint's axis, where rule 4 drops the tilts:
# exact at the nominal arm, but a true arm whose tool point is ~1 mm off that axis keeps a
# few micrometres of tilt x lever error no kept parameter holds. At 0.05 mm noise it is
# invisible; at a tracker's 0.01 mm it is the largest error left. Off the axis the same
# weights are exact.

# %%
noise = TrackerNoise(0.01, 5.0)
target = pin.SE3(np.eye(3), np.array([0.08, 0.0, 0.04]))
on_run = [point_case(s, noise) for s in SEEDS]
off_run = [point_case(s, noise, target) for s in SEEDS]
on_axis, off_axis = np.array([r[:2] for r in on_run]), np.array([r[:2] for r in off_run])
ratio_on, ratio_off = rms(on_axis[:, 0]) / rms(on_axis[:, 1]), rms(off_axis[:, 0]) / rms(off_axis[:, 1])
band_on, band_off = band([r[2] for r in on_run]), band([r[2] for r in off_run])
print(f"tracker noise model, point on the last axis:  ratio {ratio_on:.3f} "
      f"(band {band_on[0]:.2f}-{band_on[1]:.2f})")
print(f"tracker noise model, point 80 mm off the axis: ratio {ratio_off:.3f} "
      f"(band {band_off[0]:.2f}-{band_off[1]:.2f})")
assert band_off[0] < ratio_off < band_off[1] and ratio_on > 1.1 and ratio_on > ratio_off

# %% [markdown]
# ## 4. The camera: pixels, and the positions they imply
#
# One camera 4 m from the arm (focal length 1200 px, 0.5 px noise) sees two targets on the
# tool. A single pixel fixes a target only across the view: z sigma_px / f = 4000 x 0.5 /
# 1200 = 1.7 mm at 4 m. Fitted to 100 poses, the arm model predicts each target's position
# in the camera frame much better, from the covariance of arm, camera and targets: but
# along the view (depth, seen only through the perspective change of the targets' spread)
# about twice as badly as across it.

# %%
assert abs(4000 * 0.5 / 1200 - 1.67) < 0.01
stds = []
for fit, ex in camera_fits:
    model = fit.measurement
    points, arm, inst = model._targets._jacobians(em, fit.x, fit.instrument, ex.heldout.q_rad,
                                                  fit.registration.rotation, fit.identifiable.indices)
    jac = np.concatenate([arm, inst], axis=2).reshape(HELDOUT, 2, 3, -1)
    stds.append(np.sqrt(np.einsum("nkip,pq,nkiq->nki", jac, fit.joint_covariance, jac).reshape(-1, 3)))
stds = np.vstack(stds)
across, depth = rms(stds[:, :2].ravel()), rms(stds[:, 2])
print(f"camera frame: across the view {across:.3f} mm, depth {depth:.3f} mm (RMS over held-out targets)")
fig, ax = plt.subplots(figsize=(6, 3))
ax.hist([stds[:, 0], stds[:, 1], stds[:, 2]], bins=30, label=["x (across)", "y (across)", "z (depth)"])
ax.set_xlabel("Cramer-Rao std of a held-out target, mm")
ax.legend()
plt.tight_layout()
assert 0.35 < across < 0.65 and 0.75 < depth < 1.3 and depth > 1.5 * across

# %% [markdown]
# ## 5. Circle point analysis: the axes with no model
#
# Moving one joint at a time traces a circle about its axis. Forbes' least-squares plane
# (its normal: the direction) and circle (its centre: a point of the axis) give each axis
# in the tracker's frame without any kinematic model: an independent check of the
# identified ones (`ta40-calib axes DATA.csv DIR`).

# %%
ex = simulate(em, POSES, 1, noise_mm=0.01, seed=6)
fit, _ = fit_data(em, ex.calibration)
q = circle_configurations(em, em.random_configurations(1, 2)[0])  # 9 values of each joint in turn
noise_mm = np.random.default_rng(1).normal(0, 0.01, (len(q), 3))
points = ex.instrument.apply(em.positions_mm(ex.true_x, q)) + noise_mm
circles = joint_circles(MeasurementSet(q, points))
for c in compare_axes(circles, fit):
    print(f"q{c.circle.joint + 1}: radius {c.circle.radius_mm:7.1f} mm, angle to the identified axis "
          f"{1e3 * c.angle_rad:.3f} mrad, distance {c.distance_mm:.3f} mm")
fig = plt.figure(figsize=(5, 5))
ax3 = fig.add_subplot(projection="3d")
for c in circles:
    p = points[list(c.rows)]
    ax3.plot(*p.T, "o", ms=3)
    ax3.plot(*np.array([c.centre_mm - 300 * c.direction, c.centre_mm + 300 * c.direction]).T, lw=1)
ax3.set_title("circles and their axes (instrument frame, mm)")
plt.tight_layout()
assert [c.joint for c in circles] == [0, 1, 2, 3, 4]  # the tool point is on joint 6's axis
assert max(c.angle_rad for c in compare_axes(circles, fit)) < 5e-4

# %% [markdown]
# Joint 6 gives no circle: the tool point is on its axis (a circle smaller than 1000 times
# its own residual is not used). The other five axes agree with the identified model to a
# fraction of a milliradian.

# %% [markdown]
# ## 6. Circle point analysis as the fit's start
#
# The same circles give the whole arm: each error frame is turned onto its joint's measured
# axis and moved onto it, base first; what the axes leave free (the rotation about and the
# position along each axis, joint 6 without a circle, the tool point) is fitted to the
# circle points; the result is written in the fit's identifiable errors
# (`ta40-calib calibrate DATA.csv --initial axes --circles C.csv`). On arms 5 mm / 1 deg
# from nominal (four seeds, 60 poses and 9 points per joint at 0.02 mm), the estimate starts
# the fit a few tenths of a millimetre to a few millimetres from the measurements, at least
# ten times closer than the registered nominal arm (tens of millimetres away), and the fit
# reaches the same solution in at most one iteration more (which stopping test ends a fit,
# the step or the cost change, can move its count by one).

# %%
kept = analytical_elimination(em, "point")
starts = []
for seed in range(4):
    far = simulate(em, 60, 100, noise_mm=0.02, seed=seed, translation_mm=5.0, rotation_deg=1.0,
                   circle_points=9)
    q_fit, measured = far.calibration.q_rad, far.calibration.positions_mm
    nominal = em.positions_mm(np.zeros(em.n_parameters), q_fit)
    registration = register_points(nominal, measured)
    start = initial_estimate(em, far.circles, kept, q_fit, registration).start
    from_nominal, _ = fit_data(em, far.calibration, "point", kept)
    from_circles, _ = fit_data(em, far.calibration, "point", kept, start=start)
    heldout = far.heldout.q_rad
    same = np.abs(from_circles.predict_mm(heldout) - from_nominal.predict_mm(heldout)).max()
    starts.append((rms(registration.apply(nominal) - measured),
                   rms(start.registration.apply(em.positions_mm(start.x, q_fit)) - measured),
                   from_nominal.iterations, from_circles.iterations, same))
    print(f"seed {seed}: start {starts[-1][0]:6.2f} mm (nominal) vs {starts[-1][1]:.3f} mm (circles); "
          f"iterations {from_nominal.iterations} vs {from_circles.iterations}; the two solutions "
          f"predict held-out poses within {same:.1e} mm")
starts = np.array(starts)
fig, ax = plt.subplots(figsize=(5, 3))
ax.bar(np.arange(4) - 0.2, starts[:, 0], 0.4, label="nominal, registered")
ax.bar(np.arange(4) + 0.2, starts[:, 1], 0.4, label="circle point analysis")
ax.set_yscale("log")
ax.set_xlabel("seed")
ax.set_ylabel("start: RMS to the data, mm")
ax.legend()
plt.tight_layout()
assert np.all(starts[:, 1] < 0.1 * starts[:, 0]) and np.all(starts[:, 0] > 10.0)
assert np.all(starts[:, 3] <= starts[:, 2] + 1) and starts[:, 4].max() < 1e-5
