"""``ta40-calib simulate --images DIR --camera cam.yaml``: a board on a simulated TA-40 rendered
into images, then ``detect`` and ``calibrate --target`` through the command line, the
calibrated arm compared with truth.json.

Measured (seed 0, 30 + 20 images of 800 x 500 px, f = 1000 px, distorting; blur 0.5 px, noise
2 grey levels): 29 of 30 images detected; fit 0.061 px per coordinate; held-out reprojection
0.099 px RMS (validate); held-out board points against the true arm's 0.056 mm RMS, stated
0.062 mm.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from identification.cli import main
from identification.outputs import OUTPUT_KINDS, recognise_output
from identification.simulation import read_truth

from .test_board import CAMERA, write_camera_info


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    """simulate --images, detect (both sets), calibrate: the directories."""
    work = tmp_path_factory.mktemp("chain")
    write_camera_info(work / "cam.yaml", CAMERA)
    assert main(["simulate", "--camera", str(work / "cam.yaml"), "--images", str(work / "sim")]) == 0
    spec = (work / "sim" / "target.txt").read_text().strip()
    for csv, out in (("images.csv", "det"), ("heldout_images.csv", "heldout")):
        assert main(["detect", str(work / "sim" / csv), "--target", spec, "--out", str(work / out),
                     "--workers", "1"]) == 0
    assert main(["calibrate", str(work / "det" / "pixels.csv"), "--camera", str(work / "cam.yaml"),
                 "--target", str(work / "det" / "target.json"), "--pixel-noise-px", "0.1", "--model",
                 "geometric", "--out", str(work / "cal")]) == 0
    return work


def test_simulate_images_writes_an_image_set_detect_reads_with_its_truth(chain):
    sim = chain / "sim"
    rows = (sim / "images.csv").read_text().splitlines()
    assert rows[0] == "image,q1,q2,q3,q4,q5,q6" and len(rows) == 31  # 30 images by default
    assert all((sim / row.split(",")[0]).is_file() for row in rows[1:])  # relative to the CSV
    assert len((sim / "heldout_images.csv").read_text().splitlines()) == 21
    truth = json.loads((sim / "truth.json").read_text())
    assert not Path(truth["robot"]["urdf"]).is_absolute()  # relative to truth.json, found from it
    assert read_truth(str(sim / "truth.json")).urdf.is_file()
    assert len(truth["true_errors"]) == 42 and truth["noise_mm"] is None
    assert np.array(truth["heldout_true_targets_mm"]).shape == (20, 24, 3)
    assert np.array(truth["heldout_true_mm"]).shape == (20, 3)
    render = json.loads((sim / "render.json").read_text())
    assert render["target"] == (sim / "target.txt").read_text().strip()
    assert len(render["heldout_images"]) == 20
    assert recognise_output(sim) is OUTPUT_KINDS["simulate images"]
    detected = json.loads((chain / "det" / "target.json").read_text())
    assert len(detected["rejected"]) <= 3  # the board is in view and faces the camera


def test_the_calibrated_arm_from_images_predicts_the_true_board_within_its_stated_accuracy(chain, capsys):
    from identification.calibrated_model import record_model
    from identification.record import CalibrationRecord

    truth = json.loads((chain / "sim" / "truth.json").read_text())
    q = np.loadtxt(chain / "sim" / "heldout_images.csv", delimiter=",", skiprows=1, usecols=range(1, 7))
    model = record_model(CalibrationRecord.read(chain / "cal"))
    error = np.linalg.norm(model.target_positions_mm(q) - np.array(truth["heldout_true_targets_mm"]), axis=2)
    rms, stated = float(np.sqrt(np.mean(error ** 2))), float(np.sqrt(np.mean(model.target_std_mm(q) ** 2)))
    assert rms < 0.15 and rms < 3 * stated, (rms, stated)  # mm; measured 0.056 against 0.062
    assert main(["validate", str(chain / "cal"), str(chain / "heldout" / "pixels.csv"), "--camera",
                 str(chain / "cam.yaml")]) == 0
    after = float(re.search(r"after .*RMS ([0-9.]+) px", capsys.readouterr().out).group(1))
    assert after < 0.2  # px: the detector's noise, measured 0.099


def test_simulate_images_refuses_to_replace_without_force_and_never_an_input(chain, tmp_path, capsys):
    camera = str(chain / "cam.yaml")
    argv = ["simulate", "--camera", camera, "--images", str(chain / "sim"), "--poses", "2", "--heldout", "1"]
    assert main(argv) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(["simulate", "--camera", camera, "--images", str(chain), "--force", "--poses", "2",
                 "--heldout", "1"]) == 2  # it holds cam.yaml, the input
    assert (chain / "cam.yaml").is_file()
    assert main([*argv, "--force", "--seed", "1"]) == 0
    assert len((chain / "sim" / "images.csv").read_text().splitlines()) == 3


@pytest.mark.parametrize("argv, message", [
    (["--images", "D"], "--images renders through a camera: pass --camera"),
    (["--out", "D", "--camera", "C"], "--camera is for --images"),
    (["--images", "D", "--camera", "C", "--circle-points", "5"],
     "--circle-points: not simulated with --images"),
    (["--images", "D", "--camera", "CAM", "--board", "circle:diameter_mm=50"],
     "1 point(s); a board's pose on the tool needs a ChArUco board or an image target"),
])
def test_simulate_refuses_options_of_the_other_kind_of_output(argv, message, tmp_path, capsys):
    write_camera_info(tmp_path / "CAM", CAMERA)
    argv = [a if a not in ("D", "C", "CAM") else str(tmp_path / a) for a in argv]
    assert main(["simulate", *argv]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "D").exists()
