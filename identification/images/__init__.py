"""From images to pixels: target specs (:mod:`.targets`), detection (:mod:`.detect`) and a
renderer that draws targets at known poses, the truth the detector is measured against
(:mod:`.render`); SIFT matching for image targets (:mod:`.sift`)."""

from .detect import DetectionResult, TargetMismatchError, detect_charuco, detect_images, detect_target
from .render import Rendered, RenderOptions, render_target, write_image_set
from .targets import CharucoTarget, ImageTarget, Target, parse_target_spec

__all__ = ["CharucoTarget", "DetectionResult", "ImageTarget", "RenderOptions", "Rendered", "Target",
           "TargetMismatchError", "detect_charuco", "detect_images", "detect_target", "parse_target_spec",
           "render_target", "write_image_set"]
