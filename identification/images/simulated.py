"""``ta40-calib simulate --images DIR --camera cam.yaml``: images of a board on a simulated arm.

The arm, the camera pose and the board's pose on the tool are
:func:`identification.simulation.simulate_board`'s (random errors, a camera fixed in the cell,
eye-to-hand); each configuration's board pose is rendered by :func:`.render.render_target`
through the camera of ``cam.yaml`` (its distortion included), with a Gaussian blur, noise
and an uneven light (:class:`.render.RenderOptions`). DIR holds:

* ``image_0001.png``, ... and ``images.csv`` (``image,q1,...,qn``, the images relative to it):
  the calibration set ``detect`` reads;
* ``heldout_0001.png``, ... and ``heldout_images.csv``: a held-out set, the same way;
* ``target.txt``: the board's spec, the ``--target`` of ``detect``;
* ``render.json``: the truth of each image (board pose camera <- board, true corners px);
* ``truth.json``: the true arm as ``simulate`` writes it (the instrument is the camera; the
  URDF relative to DIR), with the board's pose on the tool and the held-out board points in
  the camera frame (``heldout_true_targets_mm``).

Then ``detect DIR/images.csv --target "$(cat DIR/target.txt)" --out D`` and ``calibrate
D/pixels.csv --camera cam.yaml --target D/target.json`` calibrate the arm from the images.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .render import Rendered, RenderOptions, camera_record, render_target, write_images
from .targets import Target

if TYPE_CHECKING:
    from ta40_pin.robot import Robot

    from ..instruments.camera import CameraIntrinsics
    from ..kinematic_errors import ErrorModel
    from ..simulation import BoardExperiment

__all__ = ["BOARD_SPEC", "IMAGE_SET_FILES", "SimulatedImages", "render_board_experiment",
           "write_board_simulation"]

BOARD_SPEC = "charuco:squares=7x5,square_mm=30,marker_mm=22,dictionary=5X5_100"
"""The board simulate --images draws by default: 7 x 5 squares of 30 mm, 24 corners."""

IMAGE_SET_FILES = ("images.csv", "heldout_images.csv", "target.txt", "render.json", "truth.json")
"""What :func:`write_board_simulation` writes besides the PNG images."""


@dataclass(frozen=True)
class SimulatedImages:
    """The rendered calibration and held-out images of a :class:`BoardExperiment`."""

    calibration: list[Rendered]
    heldout: list[Rendered]


def render_board_experiment(experiment: BoardExperiment, em: ErrorModel, target: Target,
                            intrinsics: CameraIntrinsics, options: RenderOptions) -> SimulatedImages:
    """Every image of ``experiment`` (calibration, then held-out), each with its own noise seed
    (``options.seed`` + its index)."""
    qs = (experiment.q_calibration, experiment.q_heldout)
    sets, start = [], 0
    for q in qs:
        poses = experiment.board_poses(em, q)
        sets.append([render_target(target, intrinsics, pose, replace(options, seed=options.seed + start + i))
                     for i, pose in enumerate(poses)])
        start += len(q)
    return SimulatedImages(*sets)


def write_board_simulation(out_dir: str | Path, robot: Robot, experiment: BoardExperiment, target: Target,
                           intrinsics: CameraIntrinsics, options: RenderOptions,
                           force: bool = False) -> SimulatedImages:
    """Render ``experiment`` and write ``out_dir`` (module docstring), whole or not at all
    (:func:`identification.outputs.atomic_output_dir`; ``force`` replaces a previous such set)."""
    from ..kinematic_errors import ErrorModel
    from ..outputs import atomic_output_dir
    from ..simulation import urdf_relative

    em = ErrorModel(robot)
    images = render_board_experiment(experiment, em, target, intrinsics, options)
    points = np.asarray(target.points_mm(), float)
    with atomic_output_dir(out_dir, force, inputs=(robot.source,)) as tmp:
        q_cal, q_val = experiment.q_calibration, experiment.q_heldout
        calibration = write_images(tmp, "images.csv", "image", images.calibration,
                                   experiment.board_poses(em, q_cal), q_cal)
        heldout = write_images(tmp, "heldout_images.csv", "heldout", images.heldout,
                               experiment.board_poses(em, q_val), q_val)
        (tmp / "target.txt").write_text(target.spec + "\n", encoding="utf-8")
        record = {"target": target.spec, "camera": camera_record(intrinsics), "options": options.__dict__,
                  "images": calibration, "heldout_images": heldout}
        (tmp / "render.json").write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
        truth = urdf_relative(experiment.truth(robot, points), Path(out_dir))
        (tmp / "truth.json").write_text(json.dumps(truth, indent=1) + "\n", encoding="utf-8")
    return images
