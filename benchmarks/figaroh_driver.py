"""Run FIGAROH's calibration on files written by bench_non_geometric.py (its own Python).

    /path/to/figaroh-venv/bin/python benchmarks/figaroh_driver.py DIR

DIR holds ``robot.urdf`` (the arm with the same point masses as ours), ``config.yaml``
(FIGAROH's unified configuration: ``full_params``, ``include_non_geometric: true``),
``calib.csv`` and ``heldout.csv`` (FIGAROH's layout: x1, y1, z1 in m, one column per
joint in rad). Fits with ``BaseCalibration`` (scipy least_squares, one pass, no outlier
loop; ``--keep-elasticity`` puts back the joint elasticity parameters that its parameter
selection drops), predicts the held-out poses with ``calc_updated_fkm`` and prints one JSON object:
time, parameters kept, the calibration residuals and the predictions (mm). Imports only
FIGAROH and what it depends on; nothing of ta40-calib.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from figaroh.calibration.base_calibration import BaseCalibration
from figaroh.calibration.calibration_tools import calc_updated_fkm
from figaroh.tools.robot import Robot


class Calibration(BaseCalibration):
    def cost_function(self, var):
        predicted = calc_updated_fkm(self.model, self.data, var, self.q_measured, self.calib_config)
        return predicted - self.PEE_measured


def main() -> None:
    directory = Path(sys.argv[1])
    keep_elasticity = "--keep-elasticity" in sys.argv
    robot = Robot(str(directory / "robot.urdf"), package_dirs=str(directory))
    calibration = Calibration(robot, str(directory / "config.yaml"))
    calibration.calib_config["known_baseframe"] = False  # the tracker is metres away, turned
    calibration.calib_config["known_tipframe"] = True  # the reflector is the URDF's tool link
    calibration.calib_config["data_file"] = str(directory / "calib.csv")
    calibration._data_path = str(directory / "calib.csv")
    start = time.perf_counter()
    calibration.initialize()
    if keep_elasticity:  # its parameter selection drops them: put them back, one a joint
        from figaroh.calibration.config import _build_elastic_param_names

        elastic = _build_elastic_param_names(robot, calibration.calib_config["actJoint_idx"])
        calibration.calib_config["param_name"] = list(calibration.calib_config["param_name"]) + elastic
        calibration.nvars = len(calibration.calib_config["param_name"])
    calibration.solve(max_iterations=1, enable_logging=False)
    seconds = time.perf_counter() - start
    var = calibration.LM_result.x
    fit = calc_updated_fkm(robot.model, robot.data, var, calibration.q_measured, calibration.calib_config)
    residual_mm = (fit - calibration.PEE_measured).reshape(3, -1).T * 1e3
    heldout = pd.read_csv(directory / "heldout.csv")
    q = np.tile(robot.q0, (len(heldout), 1))
    joints = [robot.model.names[i] for i in calibration.calib_config["actJoint_idx"]]
    for name, idx in zip(joints, calibration.calib_config["config_idx"]):
        q[:, idx] = heldout[name].to_numpy()
    config = dict(calibration.calib_config, NbSample=len(heldout))
    predicted_mm = calc_updated_fkm(robot.model, robot.data, var, q, config).reshape(3, -1).T * 1e3
    names = list(calibration.calib_config["param_name"])
    print(json.dumps({
        "seconds": seconds,
        "status": calibration.STATUS,
        "parameters": names,
        "elasticity_parameters": [n for n in names if n.startswith("k_")],
        "calibration_residuals_mm": residual_mm.tolist(),
        "heldout_predicted_mm": predicted_mm.tolist(),
    }))


if __name__ == "__main__":
    main()
