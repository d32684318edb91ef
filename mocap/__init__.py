"""mocap: multi-camera capture of surgical tools, from calibration to robot joint inputs.

Packages, by layer (docs/architecture.md):

* ``mocap.core``: shared vocabulary (errors, status codes, names, types);
* ``mocap.camera``, ``mocap.conditioning``, ``mocap.robot``, ``mocap.video``: the stages,
  pure functions on numpy arrays;
* ``mocap.io``: file formats; ``mocap.synth``: the synthetic lab; ``mocap.report``: figures
  and the HTML page; ``mocap.pipeline``: files to stages, and the runner; ``mocap.cli``: the
  command line.
"""

__version__ = "0.1.0"
