"""The one registry of pipeline steps: the ``stage`` names a pipeline file may use."""

from __future__ import annotations

from .steps_camera import step_triangulate
from .steps_conditioning import (
    step_derivatives,
    step_fill,
    step_lowpass,
    step_shaft_check,
    step_write_kinematics,
)
from .steps_output import step_export_markers, step_metrics, step_report
from .steps_reconstruct import step_reconstruct
from .steps_robot import step_dynamics, step_export, step_rcm, step_sar

STEPS = {
    "triangulate": step_triangulate,
    "reconstruct": step_reconstruct,
    "fill": step_fill,
    "lowpass": step_lowpass,
    "derivatives": step_derivatives,
    "write_kinematics": step_write_kinematics,
    "shaft_check": step_shaft_check,
    "rcm": step_rcm,
    "export": step_export,
    "sar": step_sar,
    "export_markers": step_export_markers,
    "metrics": step_metrics,
    "dynamics": step_dynamics,
    "report": step_report,
}
"""Stage name -> step function ``step(state, **parameters)``, in the order of the flow."""
