"""The 3D view: the scene objects of a calibration, its static HTML, `ta40-calib view`, and
the HTML rendered by a real (headless) browser.

Scenes are checked through meshcat's own static export: the HTML carries every scene
command (msgpack, base64), so the tests decode it and count what was really sent.
"""

from __future__ import annotations

import base64
import dataclasses
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from identification.data import read_measurements
from identification.kinematic_errors import ErrorModel
from identification.pose_table import read_pose_table
from identification.record import read_calibration, write_calibration
from identification.scene import build_scene, write_scene_html
from identification.simulation import simulate
from identification.workflow import calibrate_measurements, load_robot
from ta40_pin import CalibrationError
from ta40_pin.robots import load_robot_by_name
from ta40_pin.viewer import (
    MeshcatServer,
    chromium,
    residual_scale,
    show_arm,
    show_ghost,
    snapshot_png,
    write_static_html,
)

from .conftest import UR5_DATA

CHROMIUM = chromium()
TA40_POSES, OUTLIER_ROW = 40, 7


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def server():
    with MeshcatServer() as server:
        yield server
    assert not server.running


@pytest.fixture(scope="module")
def ta40_dir(tmp_path_factory):
    """A simulated TA-40 calibration (40 poses) with one gross outlier in row 8."""
    robot = load_robot()
    experiment = simulate(ErrorModel(robot), TA40_POSES, 1, noise_mm=0.05, seed=3)
    measured = experiment.calibration.positions_mm.copy()
    measured[OUTLIER_ROW] += [6.0, -3.0, 2.0]
    data = dataclasses.replace(experiment.calibration, observations=measured)
    out = tmp_path_factory.mktemp("view") / "ta40"
    write_calibration(out, robot, calibrate_measurements(robot, data, model="geometric"))
    return out


@pytest.fixture(scope="module")
def ur5_dir(tmp_path_factory):
    """The real UR5 laser-tracker calibration (500 poses, no outliers)."""
    robot = load_robot(UR5_DATA / "robot.urdf")
    data = read_measurements(UR5_DATA / "calib.csv", 6)
    out = tmp_path_factory.mktemp("view") / "ur5"
    write_calibration(out, robot, calibrate_measurements(robot, data, model="geometric"))
    return out


def scene_commands(html: str) -> list[dict]:
    """The meshcat commands embedded in a static export, decoded."""
    import umsgpack

    blobs = re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)
    return [umsgpack.unpackb(base64.b64decode(b)) for b in blobs]


def objects_under(commands: list[dict], prefix: str) -> dict[str, dict]:
    return {c["path"]: c["object"] for c in commands
            if c["type"] == "set_object" and c["path"].startswith(prefix)}


def vertices(obj: dict) -> np.ndarray:
    """Vertex positions (m) of a points or line-segments object, (n, 3)."""
    array = obj["geometries"][0]["data"]["attributes"]["position"]["array"]
    return np.frombuffer(array.data, dtype=np.float32).reshape(-1, 3)


def fresh(server):
    """A visualizer on the shared server, its scene emptied of earlier tests' objects."""
    vis = server.visualizer()
    vis.delete()
    return vis


@pytest.fixture(scope="module")
def ta40_scene(server, ta40_dir):
    vis = fresh(server)
    scene = build_scene(vis, ta40_dir)
    return scene, scene_commands(vis.static_html())


@pytest.fixture(scope="module")
def ur5_scene(server, ur5_dir):
    vis = fresh(server)
    scene = build_scene(vis, ur5_dir)
    return scene, scene_commands(vis.static_html())


# --------------------------------------------------------------------------- scene objects


def test_ta40_scene_draws_every_pose_its_residual_and_the_outlier(ta40_scene, ta40_dir):
    scene, commands = ta40_scene
    report = json.loads((ta40_dir / "report.json").read_text())
    assert [o["row"] for o in report["outliers"]] == [OUTLIER_ROW + 1]
    assert (scene.n_poses, scene.n_measured, scene.n_predicted, scene.n_residuals) == (TA40_POSES,) * 4
    assert scene.n_outliers == 1 and scene.arm_drawing == "visuals"
    root = "/meshcat/calibration/"
    objects = objects_under(commands, root)
    assert len(vertices(objects[root + "measured"])) == TA40_POSES
    assert len(vertices(objects[root + "predicted"])) == TA40_POSES
    name = f"residuals_x{scene.residual_scale:g}"
    assert len(vertices(objects[root + name])) == 2 * (TA40_POSES - 1)  # inliers, two ends each
    assert len(vertices(objects[root + "outlier_" + name])) == 2
    outlier_spheres = [p for p in objects if p.startswith(root + "outliers/")]
    assert len(outlier_spheres) == 1
    sphere = [c for c in commands if c["type"] == "set_transform" and c["path"] == outlier_spheres[0]]
    measured_m = read_pose_table(ta40_dir / "poses.csv", 6).measured_mm[OUTLIER_ROW] * 1e-3
    np.testing.assert_allclose(np.reshape(sphere[-1]["matrix"], (4, 4)).T[:3, 3], measured_m)
    # the calibrated arm: one mesh per <visual> of the URDF, under its joint's node
    n_visuals = (ta40_dir / "calibrated.urdf").read_text().count("<visual")
    assert len([p for p in objects if p.startswith(root + "calibrated/")]) == n_visuals
    assert any(p.startswith(root + "calibrated/joint1/joint2/") for p in objects)
    placed = [c for c in commands if c["type"] == "set_transform" and c["path"] == root + "nominal"]
    registration = np.eye(4)
    registration[:3, :3] = report["registration"]["rotation"]
    registration[:3, 3] = np.array(report["registration"]["translation_mm"]) * 1e-3
    np.testing.assert_allclose(np.reshape(placed[-1]["matrix"], (4, 4)).T, registration, atol=1e-12)
    ghost = [o for p, o in objects.items() if p.startswith(root + "nominal/")]
    assert len(ghost) == n_visuals
    assert all(o["materials"][0]["transparent"] and o["materials"][0]["opacity"] < 0.5 for o in ghost)
    assert "/meshcat/legend" in objects_under(commands, "/meshcat/legend")


def test_ur5_scene_reports_the_residual_scale_it_draws(ur5_scene, ur5_dir):
    scene, commands = ur5_scene
    report = json.loads((ur5_dir / "report.json").read_text())
    assert (scene.n_poses, scene.n_measured, scene.n_residuals, scene.n_outliers) == (500, 500, 500, 0)
    assert scene.arm_drawing == "primitives"  # the UR5 data's URDF has no visuals: a stick figure
    assert scene.residual_scale == 100.0  # 0.262 mm longest -> at most 8% of a ~0.6 m workspace
    path = f"/meshcat/calibration/residuals_x{scene.residual_scale:g}"
    segments = vertices(objects_under(commands, path)[path]).astype(float)
    poses = read_pose_table(ur5_dir / report["poses"]["file"], 6)
    measured, predicted = poses.measured_mm, poses.calibrated_mm
    np.testing.assert_allclose(segments[0::2], predicted * 1e-3, atol=1e-6)  # float32
    drawn_m = np.linalg.norm(segments[1::2] - segments[0::2], axis=1)
    true_m = np.linalg.norm(measured - predicted, axis=1) * 1e-3
    np.testing.assert_allclose(drawn_m / true_m, scene.residual_scale, rtol=1e-3)
    props = [c["value"] for c in commands if c["type"] == "set_property" and c["path"] == path]
    assert props == [scene.residual_scale]
    assert not objects_under(commands, "/meshcat/calibration/outliers/")


@pytest.mark.parametrize("case", ["ta40", "ur5"])
def test_the_camera_starts_above_the_floor_grid_and_the_grid_lies_under_every_point(case, ta40_scene,
                                                                                     ur5_scene):
    """Not below the floor (issue 20): the camera's start (meshcat's y-up camera frame: world z
    is its second coordinate) is above the grid, and the grid is under the base and every
    measured point, the TA-40's reaching below its base included."""
    _, commands = {"ta40": ta40_scene, "ur5": ur5_scene}[case]
    # the server's history holds earlier scenes' commands too: the last of each is this scene's
    *_, camera = [c["value"] for c in commands if c["type"] == "set_property"
                  and c["path"] == "/Cameras/default/rotated/<object>" and c["property"] == "position"]
    *_, grid = [c["matrix"] for c in commands if c["type"] == "set_transform" and c["path"] == "/Grid"]
    grid_z = np.array(grid).reshape(4, 4).T[2, 3]
    *_, root = [c["matrix"] for c in commands if c["type"] == "set_transform"
                and c["path"] == "/meshcat/calibration"]
    world_from_instrument = np.array(root).reshape(4, 4).T
    measured = vertices(objects_under(commands, "/meshcat/calibration/")["/meshcat/calibration/measured"])
    measured_z = measured @ world_from_instrument[2, :3] + world_from_instrument[2, 3]
    assert camera[1] > grid_z + 0.1, (camera, grid_z)
    assert grid_z <= measured_z.min() + 1e-6, (grid_z, measured_z.min())


def test_animation_steps_both_arms_and_the_marker_through_every_pose(ta40_scene):
    scene, commands = ta40_scene
    (animation,) = [c for c in commands if c["type"] == "set_animation"]
    assert animation["options"]["play"] is False
    clips = {a["path"]: a["clip"] for a in animation["animations"]}
    moving = 2 * 6  # six joints on each arm
    assert len(clips) == moving + 1 and "/meshcat/calibration/current" in clips
    for clip in clips.values():
        for track in clip["tracks"]:
            assert len(track["keys"]) == 2 * scene.animation_poses  # each pose held, then moved
    assert scene.animation_poses == TA40_POSES


def test_a_scene_of_many_poses_draws_at_most_max_poses_and_every_outlier(server, ta40_dir):
    vis = fresh(server)
    scene = build_scene(vis, ta40_dir, max_poses=10)
    commands = scene_commands(vis.static_html())
    root = "/meshcat/calibration/"
    objects = objects_under(commands, root)
    assert scene.n_poses == TA40_POSES and (scene.n_measured, scene.n_predicted) == (10, 10)
    assert OUTLIER_ROW in scene.drawn_poses and len(scene.drawn_poses) == 10
    assert len(vertices(objects[root + "measured"])) == 10
    assert scene.n_outliers == 1 and len([p for p in objects if p.startswith(root + "outliers/")]) == 1
    name = f"residuals_x{scene.residual_scale:g}"
    assert len(vertices(objects[root + name])) == 2 * 9 and scene.n_residuals == 10
    assert scene.animation_poses == 10
    assert scene.residual_scale == build_scene(fresh(server), ta40_dir).residual_scale  # from every pose


def test_residual_scale_is_a_round_factor_that_fits_the_length():
    assert residual_scale([[0.262, 0, 0]], 0.05) == 100.0  # 0.05 m / 0.262 mm = 191 -> 100
    assert residual_scale([[0.1, 0, 0]], 0.05) == 500.0
    assert residual_scale([[0.0, 0.3, 0.4]], 0.1) == 200.0
    assert residual_scale([[0.0, 0.0, 0.0]], 0.05) == 1.0


def test_example_robot_data_meshes_are_found_through_their_package_uri(server):
    """ur5_robot.urdf references package://example-robot-data/... meshes (Collada)."""
    robot = load_robot_by_name("ur5")
    vis = fresh(server)
    arm = show_arm(vis, robot, robot.random_configurations(1, seed=1)[0], "erd")
    ghost = show_ghost(vis, robot, None, "erd_ghost")
    assert arm.drawing == ghost.drawing == "visuals" and arm.n_shapes == 7
    commands = scene_commands(vis.static_html())
    meshes = objects_under(commands, "/meshcat/erd/")
    assert len(meshes) == 7 and all(o["object"]["type"] == "_meshfile_object" for o in meshes.values())
    ghost = objects_under(commands, "/meshcat/erd_ghost/")
    assert len(ghost) == 7  # the loaded triangles, in the ghost's translucent colour
    assert all(o["materials"][0]["transparent"] and o["materials"][0]["opacity"] == 0.3
               for o in ghost.values())


@pytest.mark.parametrize("name", ["ta40", "ur5", "panda"])
def test_visuals_are_placed_sized_and_coloured_as_pinocchios_geometry_model_reads_them(name):
    """yourdfpy reads the visuals and trimesh the meshes; Pinocchio's geometry model (its
    URDF parser, and assimp through coal for the meshes) is the independent reference."""
    import coal
    import pinocchio as pin

    from ta40_pin.robots import example_robots_dir
    from ta40_pin.viewer.meshes import _triangles, visual_shapes

    robot = load_robot_by_name(name)
    share = str(example_robots_dir().parent.parent)
    reference = pin.buildGeomFromUrdfString(robot.model, robot.urdf, pin.GeometryType.VISUAL,
                                            package_dirs=[share]).geometryObjects
    shapes = visual_shapes(robot, [share])
    assert shapes is not None and [s.name for s in shapes] == [o.name for o in reference]
    for shape, obj in zip(shapes, reference):
        assert shape.parent_joint == obj.parentJoint
        np.testing.assert_allclose(shape.placement, obj.placement.homogeneous, atol=1e-15)
        np.testing.assert_allclose(shape.rgba, obj.meshColor)
        geometry = obj.geometry
        if shape.kind == "cylinder":
            assert isinstance(geometry, coal.Cylinder)
            np.testing.assert_allclose(shape.size, (geometry.radius, 2 * geometry.halfLength))
        elif shape.kind == "mesh":
            assert str(shape.mesh_path) == obj.meshPath
            np.testing.assert_allclose(shape.size, obj.meshScale)
            vertices, faces = _triangles(shape.mesh_path, shape.size)
            theirs = np.array([geometry.vertex(i) for i in range(geometry.num_vertices)])
            # assimp drops a few degenerate triangles that trimesh keeps
            assert abs(len(faces) - geometry.num_tris) <= 1e-3 * geometry.num_tris
            np.testing.assert_allclose(vertices.min(axis=0), theirs.min(axis=0), atol=1e-7)  # m
            np.testing.assert_allclose(vertices.max(axis=0), theirs.max(axis=0), atol=1e-7)
        else:
            pytest.fail(f"unexpected visual {shape.kind} in {name}")


def test_mesh_files_are_found_beside_the_urdf_and_a_missing_one_gives_a_stick_figure(
        server, tmp_path, caplog):
    from ta40_pin.robot import Robot
    from ta40_pin.robots import example_robots_dir

    robot = load_robot_by_name("ur5")
    uri = "package://example-robot-data/robots/ur_description/meshes"
    relative = tmp_path / "relative.urdf"  # a relative file name is read from the URDF's directory
    meshes = os.path.relpath(example_robots_dir() / "ur_description" / "meshes", tmp_path)
    relative.write_text(robot.urdf.replace(uri, meshes))
    arm = show_arm(fresh(server), Robot.from_urdf(relative, robot.tool_frame), None, "relative")
    assert arm.drawing == "visuals" and arm.n_shapes == 7
    missing = tmp_path / "missing.urdf"  # the URI of a package that is nowhere
    missing.write_text(robot.urdf.replace(uri, "package://elsewhere/meshes"))
    arm = show_arm(fresh(server), Robot.from_urdf(missing, robot.tool_frame), None, "missing")
    assert arm.drawing == "primitives"
    assert "mesh file is not found" in caplog.text and "drawing a stick figure" in caplog.text


def test_bad_calibration_directories_name_the_missing_file(tmp_path, ta40_dir):
    with pytest.raises(CalibrationError, match="not a directory"):
        read_calibration(tmp_path / "nothing")
    with pytest.raises(CalibrationError, match="report.json not found"):
        read_calibration(tmp_path)
    old = tmp_path / "old"
    shutil.copytree(ta40_dir, old)
    (old / "poses.csv").unlink()
    with pytest.raises(CalibrationError, match="poses.csv is missing, and report.json records it"):
        write_scene_html(old)
    report = json.loads((old / "report.json").read_text())
    del report["poses"]
    (old / "report.json").write_text(json.dumps(report))
    with pytest.raises(CalibrationError, match="report.json: key 'poses.file' is missing"):
        write_scene_html(old)
    assert not (old / "scene.html").exists()


def test_the_robot_layer_imports_neither_identification_nor_meshcat():
    code = ("import sys, ta40_pin.viewer; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('identification', 'meshcat')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_the_viewer_package_exports_its_public_names_without_loading_meshcat_pillow_or_meshes():
    code = ("import sys, ta40_pin.viewer as v; "
            "assert all(getattr(v, n) is not None for n in v.__all__); "
            "heavy = {'meshcat', 'PIL', 'yourdfpy', 'trimesh'}; "
            "print(sorted({m.split('.')[0] for m in sys.modules} & heavy))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


# --------------------------------------------------------------------------- command line


def run_cli(*args):
    proc = subprocess.run([sys.executable, "-m", "identification.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=120)
    return proc.returncode, proc.stdout, proc.stderr


def test_view_no_serve_writes_the_static_html_and_exits(tmp_path, ur5_dir):
    code, out, err = run_cli("view", ur5_dir, "--no-serve", "--out", tmp_path / "ur5.html")
    assert code == 0, err
    assert "500 poses, residuals drawn x100" in out
    html = (tmp_path / "ur5.html").read_text()
    assert "new MeshCat.Viewer" in html and "<script src=" not in html  # self-contained
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ur5.html"]  # no temporary file left
    code, out, err = run_cli("view", tmp_path / "missing", "--no-serve")
    assert code == 2 and err.count("\n") == 1 and "not a directory" in err


def test_view_serves_on_localhost_until_interrupted(ta40_dir):
    proc = subprocess.Popen(
        [sys.executable, "-m", "identification.cli", "view", str(ta40_dir)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),  # as in a terminal
    )
    try:
        assert proc.stdout is not None
        lines = [proc.stdout.readline(), proc.stdout.readline()]
        assert lines[0].startswith(f"wrote {ta40_dir / 'scene.html'}"), lines
        url = re.search(r"http://\S+", lines[1]).group(0)
        assert url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(url, timeout=10) as page:
            assert "MeshCat.Viewer" in page.read().decode()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20)
        assert proc.returncode == 0, err
        assert "stopped" in out
        with pytest.raises(urllib.error.URLError):  # the server went with it
            urllib.request.urlopen(url, timeout=5)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


# --------------------------------------------------------------------------- in a browser


def screenshot(html: Path, png: Path, profile: Path) -> np.ndarray:
    """Headless Chromium's 800x600 rendering of ``html`` (WebGL by SwiftShader), RGB."""
    from PIL import Image

    assert snapshot_png(html, png, (800, 600), profile) == png
    return np.asarray(Image.open(png).convert("RGB")).astype(float)


def shows_the_arm(image: np.ndarray, without_arms: np.ndarray) -> tuple[bool, dict]:
    """Varied pixels in several colours, and the arms' part of the picture: what differs
    from the same scene rendered without them covers more than 0.3% of the picture, and
    less than 30% (the rest of the scene must be the same: not meshcat's default view)."""
    coarse = (image // 32).astype(int)
    codes = coarse[..., 0] * 64 + coarse[..., 1] * 8 + coarse[..., 2]
    counts = np.bincount(codes.ravel(), minlength=512)
    stats = {
        "std": float(image.std()),
        "colours": int((counts > 0.0005 * codes.size).sum()),
        "arm_fraction": float((np.abs(image - without_arms).max(axis=2) > 30).mean()),
    }
    ok = stats["std"] > 15 and stats["colours"] >= 8 and 0.003 < stats["arm_fraction"] < 0.3
    return ok, stats


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed")
def test_the_static_html_renders_the_arm_in_a_browser(tmp_path, server, ta40_dir):
    fresh(server)
    written = write_scene_html(ta40_dir, tmp_path / "scene.html", server)
    assert written.size_bytes == (tmp_path / "scene.html").stat().st_size
    assert written.scene.n_outliers == 1
    # the control: the same scene without the arms (the server holds it: take them out)
    vis = server.visualizer()
    vis["calibration/calibrated"].delete()
    vis["calibration/nominal"].delete()
    write_static_html(vis, tmp_path / "without_arms.html")
    # broken scenes, which must fail: an empty page, and every scene command garbled
    # (meshcat then shows its own empty default scene)
    html = (tmp_path / "scene.html").read_text()
    (tmp_path / "blank.html").write_text("")
    (tmp_path / "garbled.html").write_text(re.sub(r"base64,[A-Za-z0-9+/=]{20}", "base64,AAAA", html))

    shots = {name: screenshot(tmp_path / f"{name}.html", tmp_path / f"{name}.png", tmp_path / name)
             for name in ("scene", "without_arms", "blank", "garbled")}
    if os.environ.get("TA40_VIEWER_SCREENSHOT"):  # keep it to look at
        shutil.copy(tmp_path / "scene.png", os.environ["TA40_VIEWER_SCREENSHOT"])
    ok, stats = shows_the_arm(shots["scene"], shots["without_arms"])
    assert ok, stats
    print(f"scene rendered: {stats}")
    for broken in ("without_arms", "blank", "garbled"):
        assert not shows_the_arm(shots[broken], shots["without_arms"])[0], broken


def test_the_animations_quaternions_are_meshcats_to_the_bit():
    """The animation's quaternions, one stacked eigendecomposition for all poses (issue 22),
    are those of meshcat's set_transform, one call per matrix: random rotations, the identity
    and the half turns (where K has repeated eigenvalues)."""
    import pinocchio as pin
    from meshcat.animation import js_quaternion

    from ta40_pin.viewer.animation import js_quaternions

    np.random.seed(0)  # pin.SE3.Random draws from numpy's global generator
    matrices = np.array([pin.SE3.Random().homogeneous for _ in range(2000)]
                        + [np.eye(4), np.diag([1.0, -1, -1, 1]), np.diag([-1.0, 1, -1, 1]),
                           np.diag([-1.0, -1, 1, 1])])
    assert js_quaternions(matrices) == [js_quaternion(m) for m in matrices]


# --------------------------------------------------------------------------- without a server (issue 22)


def test_a_scene_built_without_a_server_is_the_servers_page_byte_for_byte(ta40_dir):
    """The recorder (meshcat's own scene tree and page, in this process) writes what a
    server writes for the same commands: each command it received, replayed to a server."""
    from ta40_pin.viewer import recording_visualizer

    vis = recording_visualizer()
    build_scene(vis, ta40_dir)
    frames = vis.window.frames
    assert {f[0] for f in frames} >= {b"set_object", b"set_transform", b"set_animation", b"delete"}
    with MeshcatServer() as own:
        socket = own.visualizer().window.zmq_socket
        for frame in frames:
            socket.send_multipart(list(frame))
            assert socket.recv() == b"ok"
        assert own.visualizer().static_html() == vis.static_html()


@pytest.mark.parametrize("seconds_per_pose, hold_fraction", [(1.0, 0.5), (0.7, 0.0), (1, 0.5)])
def test_the_animations_message_is_umsgpacks_to_the_byte(ta40_dir, seconds_per_pose, hold_fraction):
    """Packed by numpy where every key is floats, by umsgpack where not (an int time, from a
    whole number of seconds): the bytes of meshcat's own ``set_animation``."""
    import umsgpack
    from meshcat.commands import SetAnimation

    from identification.scene import configurations
    from ta40_pin.viewer import recording_visualizer
    from ta40_pin.viewer.animation import animate_poses, packed_set_animation

    record = read_calibration(ta40_dir)
    robot = record.calibrated_robot()
    vis = recording_visualizer()
    arm = show_arm(vis, robot, None, "arm")
    q = configurations(robot, record.robot.joints, record.poses.q_rad)
    animation = animate_poses(vis, [(arm, q), (arm, q[::-1])], {"marker": record.poses.measured_mm},
                              seconds_per_pose=seconds_per_pose, hold_fraction=hold_fraction)
    expected = umsgpack.packb(SetAnimation(animation, play=False, repetitions=1).lower())
    assert packed_set_animation(animation, play=False) == expected
    assert vis.window.frames[-1] == (b"set_animation", b"", expected)
    (track,) = [t for t in animation.clips[vis["marker"].path].tracks.values() if t.name == "position"]
    assert len(track.frames) == (2 if hold_fraction else 1) * len(q)


def test_a_urdf_without_meshes_is_drawn_from_pinocchios_geometry_as_yourdfpy_reads_it(monkeypatch):
    """Boxes, cylinders, spheres, named and inline materials: the visuals Pinocchio's geometry
    model gives (no yourdfpy import) are yourdfpy's: names, joints, sizes, colours, and
    placements to 1e-15."""
    from ta40_pin.robot import Robot
    from ta40_pin.urdf_gen import TA40_URDF_PATH
    from ta40_pin.viewer import meshes

    extra = """<material name="red"><color rgba="1 0 0 1"/></material>
<link name="extra"><visual><origin xyz="0.1 0.2 0.3" rpy="0.3 -0.2 1.1"/><geometry><box size="0.1 0.2 0.3"/>
</geometry><material name="red"/></visual><visual><geometry><sphere radius="0.05"/></geometry>
<material name="green"><color rgba="0 0.5 0 0.5"/></material></visual></link>
<joint name="extra_joint" type="fixed"><parent link="frame6"/><child link="extra"/>
<origin xyz="0 0 0.1" rpy="0 0.5 0"/></joint>
"""
    robot = Robot.from_urdf(Path(TA40_URDF_PATH).read_text().replace("</robot>", extra + "</robot>"), "tool")
    fast = {s.name: s for s in meshes.visual_shapes(robot)}
    monkeypatch.setattr(meshes, "_primitive_shapes", lambda *args: None)
    slow = {s.name: s for s in meshes.visual_shapes(robot)}
    assert fast.keys() == slow.keys() and {"extra_0", "extra_1", "link6_1"} <= fast.keys()
    for name, shape in fast.items():
        other = slow[name]
        assert (shape.parent_joint, shape.kind, shape.size, shape.rgba, shape.mesh_path) == \
            (other.parent_joint, other.kind, other.size, other.rgba, other.mesh_path), name
        np.testing.assert_allclose(shape.placement, other.placement, rtol=0, atol=1e-15)
    assert fast["extra_0"].rgba == (1.0, 0.0, 0.0, 1.0) and fast["extra_1"].rgba == (0.0, 0.5, 0.0, 0.5)


def test_writing_a_scene_file_starts_no_server(tmp_path, ta40_dir, monkeypatch):
    """``write_scene_html`` without a server (``view --no-serve``, ``report``) builds the scene
    in this process: no meshcat server, no child process."""
    import ta40_pin.viewer.server as server_module

    def no_process(*args, **kwargs):
        raise AssertionError("a process was started")

    monkeypatch.setattr(server_module.subprocess, "Popen", no_process)
    written = write_scene_html(ta40_dir, tmp_path / "scene.html")
    assert written.scene.n_poses == TA40_POSES
    assert "new MeshCat.Viewer" in (tmp_path / "scene.html").read_text()
