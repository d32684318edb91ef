"""mocap: multi-camera capture of surgical tools, from calibration to robot joint inputs.

The functions a researcher calls from a notebook are available as ``mocap.<name>`` (a
worked example is in docs/api.md). Arrays are time-first, SI units (metres, radians,
seconds, newtons), the calibration (lab) frame unless a name says otherwise. They are
imported on first use, so ``import mocap`` stays fast.

Cameras (:mod:`mocap.camera`)
    calibrate_cameras (from arrays), calibrate_folder (from a session's calib/ folder),
    CameraSet (load / save / project / triangulate / residuals), CalibrationResult,
    solve_dlt, project, decompose_dlt, triangulate_dlt, Triangulation, triangulate_trial
Signal conditioning (:mod:`mocap.conditioning`)
    fill_gaps_lagrange, fill_gaps_linear, lowpass_butterworth, winter_residual_cutoff,
    central_differences, find_segments, rigid_distance
Skill metrics (:mod:`mocap.conditioning.metrics`, docs/metrics.md)
    skill_metrics, path_length, speed, count_velocity_peaks, idle_time, economy_of_volume,
    log_dimensionless_jerk, sparc, motion_frequency_95
Tool, trocar and RCM kinematics (:mod:`mocap.robot`)
    shaft_axis, tool_tip, estimate_trocar, estimate_trocar_windows, default_rcm_frame,
    rcm_frame_from_data, rcm_frame_spread, trial_rcm_frame (the frame the pipeline uses),
    inverse_kinematics, ik_from_tip, forward_kinematics, joint_rates_from_velocity,
    joint_accelerations_from_acceleration, workspace_volume, joint_ranges, check_joint_limits
SAR models (:mod:`mocap.robot.sar`, also as ``mocap.sar``)
    sar_joints_from_tool, identify_inertial, static_forces, estimate_tip_force,
    sensor_to_frame0
Dynamics and drives (:mod:`mocap.robot.dynamics`, :mod:`mocap.robot.drives`)
    load_robot_config, RobotConfig, build_robot, run_dynamics, simulate_drives,
    simulate_motor
Readers and writers (:mod:`mocap.io`)
    read_points2d, write_points2d, read_markers3d, write_markers3d, read_kinematics,
    write_kinematics, read_joints, read_sar_joints, read_sar_forces, read_torques,
    read_motors, read_tip_forces, read_batch_table, read_result_table, read_sar_samples,
    read_c3d, write_c3d, read_trc, write_trc, read_mot, write_mot, write_mat,
    write_simulink_mat, read_trial, read_calibration_data
Types and errors (:mod:`mocap.core`)
    Observations2D, Markers3D, Kinematics, JointTrajectory, Joints, ResultTable, SarSamples
    (what the readers return, docs/api.md), MEASURED, FILLED, MISSING, STATUS_NAMES,
    MocapValueError, InputFileError, MocapWarning
Sessions, pipeline and report
    make_session, write_session (:mod:`mocap.synth`), run_trial, run_pipeline,
    digitize_trial (:mod:`mocap.pipeline`), write_report (:mod:`mocap.report`)

Packages, by layer (docs/architecture.md): ``core`` (vocabulary) < ``io`` (formats) <
``camera``, ``conditioning``, ``robot``, ``video`` (stages, pure functions on arrays) <
``synth``, ``report`` < ``pipeline`` (files to stages, the runner) < ``cli``.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

#: Public name -> module that defines it (imported on first access).
_API = {
    # cameras
    "calibrate_cameras": "mocap.camera.calibration",
    "CalibrationResult": "mocap.camera.calibration",
    "calibrate_folder": "mocap.pipeline.steps_camera",
    "triangulate_trial": "mocap.pipeline.steps_camera",
    "CameraSet": "mocap.camera.cameraset",
    "solve_dlt": "mocap.camera.dlt",
    "project": "mocap.camera.dlt",
    "decompose_dlt": "mocap.camera.dlt",
    "triangulate_dlt": "mocap.camera.triangulate",
    "Triangulation": "mocap.camera.triangulate",
    # conditioning
    "fill_gaps_lagrange": "mocap.conditioning.gaps",
    "fill_gaps_linear": "mocap.conditioning.gaps",
    "lowpass_butterworth": "mocap.conditioning.filters",
    "winter_residual_cutoff": "mocap.conditioning.filters",
    "central_differences": "mocap.conditioning.derivatives",
    "find_segments": "mocap.conditioning._common",
    "rigid_distance": "mocap.conditioning.rigid",
    # skill metrics
    "skill_metrics": "mocap.conditioning.metrics",
    "path_length": "mocap.conditioning.metrics",
    "speed": "mocap.conditioning.metrics",
    "count_velocity_peaks": "mocap.conditioning.metrics",
    "idle_time": "mocap.conditioning.metrics",
    "economy_of_volume": "mocap.conditioning.metrics",
    "log_dimensionless_jerk": "mocap.conditioning.metrics",
    "sparc": "mocap.conditioning.metrics",
    "motion_frequency_95": "mocap.conditioning.metrics",
    # tool, trocar, RCM
    "shaft_axis": "mocap.robot.tool",
    "tool_tip": "mocap.robot.tool",
    "estimate_trocar": "mocap.robot.trocar",
    "estimate_trocar_windows": "mocap.robot.trocar_windows",
    "rcm_frame_from_data": "mocap.robot.rcm",
    "default_rcm_frame": "mocap.robot.rcm",
    "rcm_frame_spread": "mocap.robot.rcm",
    "trial_rcm_frame": "mocap.pipeline.steps_robot",
    "inverse_kinematics": "mocap.robot.rcm",
    "ik_from_tip": "mocap.robot.rcm",
    "forward_kinematics": "mocap.robot.rcm",
    "joint_rates_from_velocity": "mocap.robot.rcm",
    "joint_accelerations_from_acceleration": "mocap.robot.rcm",
    "workspace_volume": "mocap.robot.workspace",
    "joint_ranges": "mocap.robot.workspace",
    "check_joint_limits": "mocap.robot.workspace",
    # SAR
    "sar_joints_from_tool": "mocap.robot.sar.kinematics",
    "identify_inertial": "mocap.robot.sar.identification",
    "static_forces": "mocap.robot.sar.statics",
    "estimate_tip_force": "mocap.robot.sar.tipforce",
    "sensor_to_frame0": "mocap.robot.sar.statics",
    # dynamics and drives
    "load_robot_config": "mocap.io.robot",
    "RobotConfig": "mocap.core.robots",
    "build_robot": "mocap.robot.dynamics",
    "run_dynamics": "mocap.robot.dynamics",
    "simulate_drives": "mocap.robot.drives",
    "simulate_motor": "mocap.robot.drives",
    # readers and writers
    "read_points2d": "mocap.io.points2d",
    "write_points2d": "mocap.io.points2d",
    "read_markers3d": "mocap.io.markers3d",
    "write_markers3d": "mocap.io.markers3d",
    "read_kinematics": "mocap.io.kinematics",
    "write_kinematics": "mocap.io.kinematics",
    "read_joints": "mocap.io.results",
    "read_sar_joints": "mocap.io.results",
    "read_sar_forces": "mocap.io.results",
    "read_torques": "mocap.io.results",
    "read_motors": "mocap.io.results",
    "read_result_table": "mocap.io.results",
    "read_tip_forces": "mocap.io.results",
    "read_batch_table": "mocap.io.results",
    "read_sar_samples": "mocap.io.sar",
    "read_c3d": "mocap.io.c3d",
    "write_c3d": "mocap.io.c3d",
    "read_trc": "mocap.io.opensim",
    "write_trc": "mocap.io.opensim",
    "read_mot": "mocap.io.opensim",
    "write_mot": "mocap.io.opensim",
    "write_mat": "mocap.io.matlab",
    "write_simulink_mat": "mocap.io.matlab",
    "read_trial": "mocap.io.trial",
    "read_calibration_data": "mocap.io.calibration",
    # types and errors
    "Observations2D": "mocap.core.types",
    "Markers3D": "mocap.core.types",
    "Kinematics": "mocap.core.types",
    "JointTrajectory": "mocap.core.types",
    "Joints": "mocap.core.types",
    "ResultTable": "mocap.core.types",
    "SarSamples": "mocap.core.types",
    "MEASURED": "mocap.core.vocabulary",
    "FILLED": "mocap.core.vocabulary",
    "MISSING": "mocap.core.vocabulary",
    "STATUS_NAMES": "mocap.core.vocabulary",
    "MocapValueError": "mocap.core.errors",
    "InputFileError": "mocap.core.errors",
    "MocapWarning": "mocap.core.errors",
    # sessions, pipeline, report
    "make_session": "mocap.synth.lab",
    "write_session": "mocap.synth.session",
    "run_trial": "mocap.pipeline.runner",
    "run_pipeline": "mocap.pipeline.runner",
    "digitize_trial": "mocap.pipeline.digitize",
    "write_report": "mocap.report.write",
}

#: Subpackages reachable as attributes (``mocap.camera`` ...) without importing them first.
_SUBPACKAGES = {
    "core": "mocap.core", "io": "mocap.io", "camera": "mocap.camera", "conditioning": "mocap.conditioning",
    "robot": "mocap.robot", "sar": "mocap.robot.sar", "video": "mocap.video", "synth": "mocap.synth",
    "report": "mocap.report", "pipeline": "mocap.pipeline",
}

__all__ = sorted(_API)


def __getattr__(name: str):
    if name in _API:
        value = getattr(importlib.import_module(_API[name]), name)
    elif name in _SUBPACKAGES:
        value = importlib.import_module(_SUBPACKAGES[name])
    else:
        raise AttributeError(f"module 'mocap' has no attribute {name!r}")
    globals()[name] = value          # later lookups skip __getattr__
    return value


def __dir__():
    return sorted(set(globals()) | set(_API) | set(_SUBPACKAGES))
