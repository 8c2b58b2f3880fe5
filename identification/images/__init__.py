"""From images to pixels: target specs (:mod:`.targets`), detection (:mod:`.detect`) and a
renderer that draws targets at known poses, the truth the detector is measured against
(:mod:`.render`)."""

from .detect import DetectionResult, TargetMismatchError, detect_charuco, detect_images
from .render import Rendered, RenderOptions, render_charuco, write_image_set
from .targets import CharucoTarget, parse_target_spec

__all__ = ["CharucoTarget", "DetectionResult", "RenderOptions", "Rendered", "TargetMismatchError",
           "detect_charuco", "detect_images", "parse_target_spec", "render_charuco", "write_image_set"]
