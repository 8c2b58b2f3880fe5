"""From images to pixels: target specs (:mod:`.targets`), detection (:mod:`.detect`) and a
renderer that draws targets at known poses, the truth the detector is measured against
(:mod:`.render`); SIFT matching for image targets (:mod:`.sift`), circles (:mod:`.circle`),
the ``detect`` command (:mod:`.command`), a board on a simulated arm rendered into an image
set (:mod:`.simulated`, ``simulate --images``).

Names load on first use: the command line imports :mod:`.command` to build its parser
without numpy or OpenCV.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["CharucoTarget", "CircleTarget", "DetectionResult", "ImageTarget", "RenderOptions", "Rendered",
           "Target", "TargetFile", "TargetMismatchError", "detect_charuco", "detect_images", "detect_target",
           "parse_target_spec", "read_target_file", "render_target", "write_image_set"]

_HOME = {
    "CharucoTarget": "targets", "CircleTarget": "targets", "ImageTarget": "targets", "Target": "targets",
    "parse_target_spec": "targets", "TargetFile": "targets", "read_target_file": "targets",
    "DetectionResult": "detect", "TargetMismatchError": "detect", "detect_charuco": "detect",
    "detect_images": "detect", "detect_target": "detect",
    "RenderOptions": "render", "Rendered": "render", "render_target": "render", "write_image_set": "render",
}


def __getattr__(name: str) -> Any:
    if name not in _HOME:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f".{_HOME[name]}", __name__), name)
