"""The pipeline: glue between files and stages, and the runner of pipeline files over trials.

* :mod:`~mocap.pipeline.runner`: pipeline files, ``run_trial`` / ``run_pipeline``, staging;
* :mod:`~mocap.pipeline.cluster`: ``run_pipeline`` on a Dask cluster (optional ``mocap[cluster]``);
* :mod:`~mocap.pipeline.result`: :class:`TrialResult`; :mod:`~mocap.pipeline.processes`: whether
  a process is alive (the sweeps of dead runs' folders);
* :mod:`~mocap.pipeline.state`: :class:`TrialState`, what one trial's steps share;
* :mod:`~mocap.pipeline.registry`: ``STEPS``, the stage names a pipeline file may use;
* ``steps_camera``, ``steps_conditioning``, ``steps_robot``, ``steps_output``: the steps by
  stage group, and the file-level functions the CLI calls (``calibrate_folder``,
  ``triangulate_trial``, ``dynamics_of_joints`` ...);
* :mod:`~mocap.pipeline.digitize`: digitising markers from video files.

No module here imports another that imports it back, lazily or not; docs/architecture.md
shows their order.
"""
