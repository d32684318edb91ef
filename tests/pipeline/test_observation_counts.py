"""One count of observations used: triangulation.json's ``n_used`` is the number of
observations its RMS and median are computed over (those of two-or-more-camera solves)."""

import numpy as np

from helpers import four_cameras
from mocap.camera.dlt import project
from mocap.camera.triangulate import triangulate_dlt
from mocap.pipeline.steps_camera import triangulation_summary

DLT, *_ = four_cameras()


def test_single_view_observations_are_not_counted_as_used():
    rng = np.random.default_rng(3)
    X = rng.uniform(0, 1, (40, 2, 3))
    uv = project(DLT, X) + rng.normal(0, 0.3, (4, 40, 2, 2))
    uv[1:, :6, 0] = np.nan                   # camera 0 alone sees marker 0 in frames 0-5
    uv[2:, 10:13, 1] = np.nan                # cameras 0 and 1 see marker 1 in frames 10-12
    tri = triangulate_dlt(DLT, uv)
    s = triangulation_summary(tri, cameras=["c0", "c1", "c2", "c3"], markers=["A", "B"])
    c0 = s["cameras"]["c0"]
    # The residuals the RMS is computed over: camera 0's observations of triangulated points.
    e = tri.camera_residual_px[0][np.isfinite(tri.camera_residual_px[0]) & tri.used[0]]
    assert c0["n_used"] == e.size == 80 - 6
    assert c0["rms_px"] == np.sqrt(np.mean(e**2))
    assert c0["n_single_view"] == 6 and c0["n_rejected"] == 0
    assert s["cameras"]["c1"]["n_used"] == 80 - 6 and s["cameras"]["c1"]["n_single_view"] == 0
    assert s["cameras"]["c2"]["n_used"] == 80 - 6 - 3
