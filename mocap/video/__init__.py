"""Markers from video: blob detection, tracking across frames, labelling across cameras, rendering.

* :mod:`~mocap.video.detect`: bright-blob detection with sub-pixel centroids;
* :mod:`~mocap.video.tracking`: tracks across frames and labels across cameras;
* :mod:`~mocap.video.render`: synthetic marker images (for the synthetic lab and tests).

Reading and writing video files is :mod:`mocap.io.video`; the file-level digitiser that
ties them together is :mod:`mocap.pipeline.digitize`.
"""
