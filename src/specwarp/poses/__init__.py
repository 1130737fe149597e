"""Camera poses in time, below every area that moves a camera (eval, demo, apps, streaming):

* :mod:`.interpolate`: quaternions, slerp and :func:`interpolate_camera` (the one camera between two poses);
* :mod:`.motions`: the named motions of ``specwarp eval`` (``sideways``, ``forward``, ``orbit``,
  ``turn``, ``sideways-turn``, ``head``), scaled to the scene;
* :mod:`.trajectory`: the trajectory file (one parser), the periodic loops of streaming
  (``head-wander``, ``orbit-swing``, ``sway``) and :func:`pose_source`.

Every name means one motion everywhere (docs/conventions.md §9).
"""
from __future__ import annotations

from . import interpolate, motions, trajectory
from .interpolate import interpolate_camera, quaternion_to_rotation, rotation_to_quaternion, slerp
from .motions import MOTIONS, MotionError, make, timed, times
from .trajectory import LOOPS, Trajectory, TrajectoryError, generated, load_trajectory, pose_source, sample, save_trajectory

__all__ = ["interpolate", "motions", "trajectory", "interpolate_camera", "quaternion_to_rotation", "rotation_to_quaternion",
           "slerp", "MOTIONS", "MotionError", "make", "timed", "times", "LOOPS", "Trajectory", "TrajectoryError",
           "generated", "load_trajectory", "pose_source", "sample", "save_trajectory"]
