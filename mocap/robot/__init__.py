"""The tool and the robots that would reproduce its motion.

* :mod:`~mocap.robot.tool`: the shaft line through the tool's markers and its tip;
* :mod:`~mocap.robot.trocar`: the trocar (pivot) point from the shaft lines (§g), and
  :mod:`~mocap.robot.trocar_windows` its drift over sliding windows;
* :mod:`~mocap.robot.rcm`: the RCM frame, inverse and forward kinematics, joint rates (§f);
* :mod:`~mocap.robot.workspace`: workspace volume, joint ranges and limits (§f.5);
* :mod:`~mocap.robot.sar`: the surgical assistance robot's kinematics and force models (§b-§e);
* :mod:`~mocap.robot.dynamics` and :mod:`~mocap.robot.drives`: Pinocchio rigid-body
  dynamics and DC-motor + PID drives (§h), imported on first use (Pinocchio is heavy).

The RCM functions are re-exported here. Arrays are time-first, metres and radians, lab
(calibration) frame unless a name says otherwise.
"""

from .rcm import (
    DEFAULT_MAX_PHI2_RAD,
    DEFAULT_MIN_S3_M,
    FRAME_SPREAD_MAX_DEG,
    default_rcm_frame,
    forward_kinematics,
    ik_jacobian,
    joint_covariance,
    ik_from_tip,
    inverse_kinematics,
    joint_accelerations_from_acceleration,
    joint_rates_from_velocity,
    rcm_frame_from_data,
    rcm_frame_spread,
    rotation_angle_deg,
    tool_velocities,
    validate_rotation,
)
from .tool import shaft_axis, tool_tip
from .trocar import (
    TrocarCovariance,
    TrocarEstimate,
    estimate_trocar,
    trocar_covariance,
    trocar_covariance_sandwich,
    trocar_point_sensitivity,
    trocar_point_weights,
    trocar_uncertainty,
)
from .trocar_windows import TrocarDrift, estimate_trocar_windows
from .workspace import JointLimitReport, check_joint_limits, joint_ranges, workspace_volume

__all__ = [
    "shaft_axis", "tool_tip",
    "TrocarEstimate", "TrocarDrift", "estimate_trocar", "estimate_trocar_windows",
    "DEFAULT_MAX_PHI2_RAD", "DEFAULT_MIN_S3_M", "validate_rotation", "rcm_frame_from_data",
    "default_rcm_frame", "rcm_frame_spread", "rotation_angle_deg", "FRAME_SPREAD_MAX_DEG",
    "inverse_kinematics", "ik_from_tip", "forward_kinematics", "tool_velocities",
    "joint_rates_from_velocity", "joint_accelerations_from_acceleration",
    "ik_jacobian", "joint_covariance", "TrocarCovariance", "trocar_covariance", "trocar_covariance_sandwich",
    "trocar_point_sensitivity", "trocar_point_weights", "trocar_uncertainty",
    "workspace_volume", "joint_ranges", "JointLimitReport", "check_joint_limits",
]
