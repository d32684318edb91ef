"""Cameras: the 11-parameter DLT, calibration from control points, triangulation.

* :mod:`~mocap.camera.dlt`: the DLT model, its calibration, decomposition and refinement (§a);
* :mod:`~mocap.camera.triangulate`: vectorised least-squares triangulation (§a.5);
* :mod:`~mocap.camera.cameraset`: :class:`CameraSet`, the named cameras every later stage
  receives (project / triangulate / residuals / load / save);
* :mod:`~mocap.camera.calibration`: a calibrated set with reconstruction and leave-one-out errors.
"""

from .calibration import CalibrationResult, calibrate_cameras
from .cameraset import CameraSet
from .triangulate import Triangulation, triangulate_dlt

__all__ = ["CameraSet", "CalibrationResult", "calibrate_cameras", "Triangulation", "triangulate_dlt"]
