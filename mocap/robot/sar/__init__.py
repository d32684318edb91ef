"""SAR models (equations.md §b-§e): kinematics, inertial identification, tip force.

A surgical assistance robot (cartesian robot, q1..q3) holds a straight manipulator through a
passive U-joint (q4, q5) at A; the manipulator rests on a fixed support B; a force sensor at
A gives ``F_A`` and the models turn it into the force ``F_D`` at the tip D.

Conventions (§0): frame 0 has **Y0 up** (gravity ``(0, -g, 0)``), X0 lateral, Z0 along the
manipulator at zero joints. ``F_A`` is the force **on the manipulator by the robot** (a
sensor usually reports the opposite, see :func:`sensor_to_frame0`); ``F_D`` is the force
**on the tip by the environment**; ``F_B`` is the frictionless support reaction. SI units.
The force models assume the DH offset d = 0 (A, B, C, D collinear).
"""

from .identification import InertialEstimate, identify_inertial
from .kinematics import (
    JOINT_TYPES,
    R_SAR_LAB_DEFAULT,
    ForwardKinematics,
    SarJoints,
    build_pinocchio_model,
    dh_parameters,
    dh_transforms,
    forward_kinematics,
    passive_joints,
    sar_joints_from_tool,
    tool_axes,
)
from .metrics import ErrorSummary, absolute_relative_error, error_summary
from .statics import (
    HEX6_SIGMA_N,
    SENSOR_MOUNTINGS,
    StaticForces,
    add_sensor_noise,
    frame0_to_sensor,
    sensor_noise_cov,
    sensor_rotation,
    sensor_to_frame0,
    static_forces,
)
from .tipforce import REASONS, TipForceEstimate, estimate_tip_force, support_basis

__all__ = [
    "JOINT_TYPES",
    "R_SAR_LAB_DEFAULT",
    "HEX6_SIGMA_N",
    "SENSOR_MOUNTINGS",
    "REASONS",
    "ForwardKinematics",
    "SarJoints",
    "StaticForces",
    "InertialEstimate",
    "TipForceEstimate",
    "ErrorSummary",
    "dh_parameters",
    "dh_transforms",
    "forward_kinematics",
    "tool_axes",
    "passive_joints",
    "sar_joints_from_tool",
    "build_pinocchio_model",
    "sensor_rotation",
    "sensor_to_frame0",
    "frame0_to_sensor",
    "add_sensor_noise",
    "sensor_noise_cov",
    "static_forces",
    "identify_inertial",
    "estimate_tip_force",
    "support_basis",
    "absolute_relative_error",
    "error_summary",
]
