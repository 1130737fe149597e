"""Applications of one RGBZ ray tree (paper §1, Fig. 10): stereo, multi-view, depth of field,
motion blur and their combinations, built on the warping client (:mod:`specwarp.client`).

* :mod:`specwarp.apps.rig`: the camera rigs (eye offsets, sheared thin-lens samples, camera paths).
* :mod:`specwarp.apps.views`: the applications as functions of a ``Warper``.
* :mod:`specwarp.apps.groundtruth`: the renderer's ground truth of the same rigs.
* :mod:`specwarp.apps.images`: side-by-side, anaglyph and quilt images, PNG/EXR output.
* :mod:`specwarp.cli.apps`: ``specwarp stereo | multiview | dof | motion-blur``.
"""
from .rig import (
    AppError,
    Exposure,
    eye_offsets,
    fibonacci_disk,
    interpolate_camera,
    lens_cameras,
    multiview_cameras,
    path_cameras,
    shifted_pinhole,
    shutter_times,
    stereo_cameras,
)
from .views import (
    Exposed,
    MultiviewResult,
    PreparedTree,
    StereoResult,
    depth_of_field,
    expose,
    eye_exposures,
    motion_blur,
    multiview,
    prepare,
    stereo,
)

__all__ = [
    "AppError", "Exposure", "eye_offsets", "fibonacci_disk", "interpolate_camera", "lens_cameras",
    "multiview_cameras", "path_cameras", "shifted_pinhole", "shutter_times", "stereo_cameras",
    "Exposed", "MultiviewResult", "StereoResult", "depth_of_field", "expose", "eye_exposures",
    "motion_blur", "multiview", "stereo", "PreparedTree", "prepare",
]
