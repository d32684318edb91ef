"""A calibrated set of cameras: the object every later stage receives.

Modelled on aniposelib's ``CameraGroup``: it owns projection, triangulation and
residuals, and converts to and from a plain dict (the body of ``calibration.json``;
:mod:`mocap.io.calibration` does the file; :meth:`CameraSet.load` and
:meth:`CameraSet.save` call it).

Each camera is either an 11-parameter DLT camera (model ``"dlt"``, the default) or a
pinhole with Brown–Conrady distortion (model ``"brown"``, :class:`BrownCamera`). ``dlt``
always holds the DLT of the linear part (for a Brown camera, of the undistorted pinhole
``K [R | t]``); triangulation maps a Brown camera's observations to that pinhole first.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from mocap.camera.dlt import camera_center, decompose_dlt, flip_image_origin, project, projection_from_dlt
from mocap.camera.distortion import BrownCamera, ProfileLens
from mocap.core.errors import InputFileError, MocapValueError
from mocap.core.types import Observations2D, names_text
from mocap.camera.triangulate import Triangulation, triangulate_dlt

CALIBRATION_FORMAT = "mocap.calibration/1"


@dataclass(frozen=True, repr=False)
class CameraSet:
    """Named DLT cameras.

    Attributes
    ----------
    names : tuple of str, length C
    dlt : ndarray, shape (C, 11)
    info : tuple of dict, length C
        Per-camera quality figures from calibration (``rms_px``, ``n_points``,
        ``residuals_px`` ...), carried through ``to_dict`` / ``from_dict``.
    lenses : tuple of (BrownCamera, ProfileLens or None), length C
        The Brown model of each camera, None for a DLT camera (default: all DLT). A
        Brown camera's ``dlt`` row is then replaced by its pinhole's DLT. A
        :class:`ProfileLens` (a DLTdv8 / easyWand camera profile) keeps the camera's DLT,
        made for undistorted pixels, and only undistorts the observations.

    Examples
    --------
    >>> from mocap.camera.dlt import dlt_from_projection
    >>> K = np.array([[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]])
    >>> P = [K @ np.hstack([np.eye(3), [[dx], [0.0], [2.0]]]) for dx in (0.0, -0.5)]   # 0.5 m baseline
    >>> cams = CameraSet(("left", "right"), np.stack([dlt_from_projection(p) for p in P]))
    >>> uv = cams.project([[0.0, 0.0, 0.0], [0.1, 0.05, 0.2]])  # (C, N, 2) pixels
    >>> uv[:, 0]
    array([[320., 240.],
           [120., 240.]])
    >>> np.round(cams.triangulate(uv).points_m, 9) + 0.0         # back to metres
    array([[0.  , 0.  , 0.  ],
           [0.1 , 0.05, 0.2 ]])
    >>> cams
    CameraSet(cameras 2: 'left', 'right', model dlt, dlt (2, 11))

    Observations carry their cameras' names, and are matched to the calibration by them
    (a plain array is taken in the order of :attr:`names`):

    >>> from mocap.core.types import Observations2D
    >>> obs = Observations2D(("right", "left"), ("T1", "T2"), np.arange(1), uv[::-1, None])
    >>> np.round(cams.triangulate(obs).points_m[0], 9) + 0.0     # (T, M, 3) whatever the order
    array([[0.  , 0.  , 0.  ],
           [0.1 , 0.05, 0.2 ]])
    """

    names: tuple
    dlt: np.ndarray
    info: tuple = field(default=())
    lenses: tuple = field(default=())

    def __post_init__(self):
        lenses = tuple(self.lenses) if self.lenses else (None,) * len(self.names)
        if len(lenses) != len(self.names) or any(x is not None and not isinstance(x, (BrownCamera, ProfileLens))
                                                 for x in lenses):
            raise MocapValueError(f"a camera set needs one BrownCamera, ProfileLens or None per camera, got "
                                  f"{len(lenses)}")
        dlt = np.array(self.dlt, dtype=float)
        if any(x is not None for x in lenses) and dlt.shape == (len(lenses), 11):
            for c, lens in enumerate(lenses):
                if isinstance(lens, BrownCamera):
                    dlt[c] = lens.pinhole_dlt()
        if dlt.ndim != 2 or dlt.shape[1] != 11:
            raise MocapValueError(f"a camera set needs (C, 11) DLT parameters, got shape {dlt.shape}")
        if len(self.names) != len(dlt):
            raise MocapValueError(f"{len(self.names)} camera names for {len(dlt)} DLT parameter sets")
        if len(set(self.names)) != len(self.names):
            raise MocapValueError(f"duplicate camera names in {list(self.names)}")
        if not np.all(np.isfinite(dlt)):
            raise MocapValueError("DLT parameters must be finite numbers")
        M = projection_from_dlt(dlt)[:, :, :3]
        scale = np.abs(M).reshape(len(dlt), -1).max(axis=1) ** 3
        bad = [n for n, d, s in zip(self.names, np.abs(np.linalg.det(M)), scale) if not d > 1e-12 * s]
        if bad:
            raise MocapValueError(f"camera {bad[0]!r}: its DLT parameters describe no camera (the 3 x 3 part "
                                  "of the projection is singular); recalibrate it")
        object.__setattr__(self, "names", tuple(str(n) for n in self.names))
        object.__setattr__(self, "dlt", dlt)
        info = tuple(self.info) if self.info else tuple({} for _ in self.names)
        object.__setattr__(self, "info", info)
        object.__setattr__(self, "lenses", lenses)

    @classmethod
    def from_models(cls, names, models, info=()) -> "CameraSet":
        """Cameras from a list of models: each an (11,) DLT array or a :class:`BrownCamera`."""
        lenses = tuple(m if isinstance(m, BrownCamera) else None for m in models)
        dlt = np.array([m.pinhole_dlt() if isinstance(m, BrownCamera) else np.asarray(m, dtype=float)
                        for m in models])
        return cls(tuple(names), dlt, tuple(info), lenses)

    @property
    def models(self) -> tuple:
        """``"dlt"`` or ``"brown"`` per camera (a DLT camera with a lens profile is ``"dlt"``)."""
        return tuple("brown" if isinstance(x, BrownCamera) else "dlt" for x in self.lenses)

    @property
    def has_distortion(self) -> bool:
        """True when some camera has non-zero lens distortion (its DLT alone is not the camera)."""
        return any(x is not None and x.has_distortion for x in self.lenses)

    def __len__(self) -> int:
        return len(self.names)

    def __repr__(self) -> str:
        models = self.models
        kinds = f"model {models[0]}" if len(set(models)) == 1 else f"models {', '.join(models)}"
        return f"CameraSet(cameras {names_text(self.names)}, {kinds}, dlt {tuple(self.dlt.shape)})"

    # ---------------------------------------------------------------- geometry
    def project(self, points) -> np.ndarray:
        """Pixels of 3D points in every camera.

        Parameters
        ----------
        points : array_like, shape (..., 3)
            Metres, calibration frame.

        Returns
        -------
        ndarray, shape (C, ..., 2)
        """
        uv = project(self.dlt, points)
        for c, lens in enumerate(self.lenses):
            if isinstance(lens, ProfileLens):
                uv[c] = lens.distort_pixels(uv[c])
            elif lens is not None and lens.has_distortion:
                uv[c] = lens.project(points)
        return uv

    def undistort(self, uv) -> np.ndarray:
        """Observations (C, ..., 2) mapped to the pixels of each camera's ideal pinhole (its ``dlt``).

        DLT cameras are returned unchanged; NaN stays NaN.
        """
        out = np.array(uv, dtype=float)
        for c, lens in enumerate(self.lenses):
            if lens is not None and lens.has_distortion:
                out[c] = lens.undistort_pixels(out[c])
        return out

    def distort(self, uv_ideal) -> np.ndarray:
        """Inverse of :meth:`undistort`: ideal pinhole pixels (C, ..., 2) -> observed pixels."""
        out = np.array(uv_ideal, dtype=float)
        for c, lens in enumerate(self.lenses):
            if lens is not None and lens.has_distortion:
                out[c] = lens.distort_pixels(out[c])
        return out

    def triangulate(self, uv, *, cameras=None, **options) -> Triangulation:
        """Triangulate observations; the options are those of :func:`mocap.camera.triangulate.triangulate_dlt`.

        Parameters
        ----------
        uv : Observations2D or array_like, shape (C, ..., 2)
            Pixels (NaN where not seen). An :class:`~mocap.core.types.Observations2D` is
            matched to these cameras **by name**: its cameras may come in any order, and
            may be fewer (a calibrated camera with no observation sees nothing); one it has
            that is not calibrated is refused in one line. A plain array is **positional**:
            ``uv[c]`` must be camera ``names[c]``, and nothing can check it (cameras in
            the wrong order give large residuals, not an error); pass ``cameras`` to have
            it matched by name too.
        cameras : sequence of str, optional
            The camera of each row of a plain array ``uv``.
        **options
            ``weighting``, ``reject_outliers``, ``gross_error_px`` ... of
            :func:`~mocap.camera.triangulate.triangulate_dlt`.

        Returns
        -------
        Triangulation
            Points ``(..., 3)`` m (``(T, M, 3)`` for an Observations2D); its camera axis
            (``used``, ``camera_residual_px``) is this set's, in the order of :attr:`names`.

        Raises
        ------
        MocapValueError
            Observations of a camera this set does not have, or ``uv`` that is no array of
            pixels of these cameras.

        Notes
        -----
        Brown cameras: the observations are undistorted to the ideal pinhole first, and
        the residuals are then measured against the observed (distorted) pixels.
        """
        if isinstance(uv, Observations2D):
            if cameras is not None:
                raise MocapValueError("triangulate: an Observations2D names its cameras; pass cameras= with a "
                                      "plain array only")
            obs = self._aligned(uv.cameras, uv.uv)
        else:
            try:
                obs = np.asarray(uv, dtype=float)
            except (TypeError, ValueError):
                raise MocapValueError(f"triangulate: expected an Observations2D or an array (C, ..., 2) of pixels "
                                      f"of the cameras {', '.join(map(repr, self.names))}, got "
                                      f"{type(uv).__name__}") from None
            if cameras is not None:
                obs = self._aligned(tuple(str(c) for c in cameras), obs)
        if not self.has_distortion:
            return triangulate_dlt(self.dlt, obs, **options)
        tri = triangulate_dlt(self.dlt, self.undistort(obs), **options)
        with np.errstate(invalid="ignore", divide="ignore"):
            cam_err = np.linalg.norm(obs - self.project(tri.points_m), axis=-1)          # (C, ...)
            sq = np.where(tri.used, cam_err, 0.0) ** 2
            resid = np.sqrt(sq.sum(axis=0) / tri.n_cameras)
        resid = np.where(tri.n_cameras >= 2, resid, np.nan)
        return replace(tri, camera_residual_px=cam_err, residual_px=resid)

    def _aligned(self, names, uv) -> np.ndarray:
        """Observations ``uv`` (len(names), ..., 2) rearranged to this set's cameras (NaN for the unseen)."""
        uv = np.asarray(uv, dtype=float)
        if uv.ndim < 2 or uv.shape[0] != len(names) or uv.shape[-1] != 2:
            raise MocapValueError(f"triangulate: observations must be (C, ..., 2) with C = {len(names)} cameras "
                                  f"({', '.join(map(repr, names))}), got shape {uv.shape}")
        if len(set(names)) != len(names):
            raise MocapValueError(f"triangulate: camera names listed twice in {list(names)}")
        unknown = [c for c in names if c not in self.names]
        if unknown:
            from mocap.core.hints import closest

            spare = [n for n in self.names if n not in names] or list(self.names)
            near = next((n for n in spare if n.lower() == unknown[0].lower()), None) or closest(unknown[0], spare)
            hint = f" (did you mean {near!r}?)" if near else ""
            raise MocapValueError(f"triangulate: the observations' camera(s) {', '.join(map(repr, unknown))} are not "
                                  f"in the calibration, which has {', '.join(map(repr, self.names))}{hint}; rename "
                                  "them, or leave them out with obs.camera_subset([...])")
        out = np.full((len(self.names),) + uv.shape[1:], np.nan)
        out[[self.names.index(c) for c in names]] = uv
        return out

    def residuals(self, points, uv) -> np.ndarray:
        """Reprojection residuals (observed - projected), shape (C, ..., 2), pixels."""
        return np.asarray(uv, dtype=float) - self.project(points)

    def centers(self) -> np.ndarray:
        """Optical centres, shape (C, 3), metres."""
        return camera_center(self.dlt)

    def geometry(self):
        """Decomposition ``K R [I | -C]`` of each camera (list of :class:`CameraGeometry`)."""
        return [decompose_dlt(L) for L in self.dlt]

    def subset(self, names) -> "CameraSet":
        """The cameras ``names`` in that order; error naming any that are absent."""
        names = list(names)
        missing = [n for n in names if n not in self.names]
        if missing:
            raise MocapValueError(
                f"camera(s) {', '.join(map(repr, missing))} not in the calibration "
                f"(it has {', '.join(map(repr, self.names))})"
            )
        idx = [self.names.index(n) for n in names]
        return CameraSet(tuple(names), self.dlt[idx], tuple(self.info[i] for i in idx),
                         tuple(self.lenses[i] for i in idx))

    # ---------------------------------------------------------------- dict form
    def to_dict(self, **extra) -> dict:
        """The ``calibration.json`` body (format ``mocap.calibration/1``)."""
        cams = []
        for name, L, info, lens in zip(self.names, self.dlt, self.info, self.lenses):
            cam = {"name": name}
            if isinstance(lens, BrownCamera):
                cam.update(lens.to_dict())
            elif "model" in info or lens is not None:
                cam["model"] = "dlt"
            cam["dlt"] = [float(x) for x in L]
            if isinstance(lens, ProfileLens):
                cam["lens_profile"] = lens.to_dict()
            cam.update({k: v for k, v in info.items() if k not in ("name", "dlt", "model", "K", "distortion", "R",
                                                                    "t_m", "lens_profile")})
            cam.setdefault("center_m", [float(x) for x in camera_center(L)])
            cams.append(cam)
        out = {"format": CALIBRATION_FORMAT}
        out.update({k: v for k, v in extra.items() if k != "cameras"})
        out["cameras"] = cams
        return out

    # ---------------------------------------------------------------- files
    @classmethod
    def load(cls, path, *, camera_names=None, image_height_px: float | None = None) -> "CameraSet":
        """Cameras from ``calibration.json`` or a DLTdv/Argus 11 x C coefficient CSV.

        Parameters
        ----------
        path : path-like
        camera_names : sequence of str, optional
            DLTdv files only: names of the C columns (default ``cam1`` ...).
        image_height_px : float, optional
            DLTdv files only: the coefficients use a lower-left pixel origin; convert them.

        Raises
        ------
        InputFileError
            Naming the file and the bad field.
        """
        from mocap.io.calibration import read_calibration_data

        data = read_calibration_data(path, camera_names=camera_names)
        try:
            cams = cls.from_dict(data)
            if image_height_px is not None and data.get("format") == "dltdv":
                cams = CameraSet(cams.names, flip_image_origin(cams.dlt, image_height_px), cams.info)
        except MocapValueError as exc:   # the cameras, as converted, are the file's
            raise InputFileError(path, str(exc).removeprefix("calibration: ")) from None
        return cams

    @classmethod
    def for_trial(cls, cfg) -> "CameraSet":
        """A trial's calibration (``cfg``: :class:`mocap.io.trial.TrialConfig`).

        A DLTdv/Argus coefficient CSV takes its column names from ``[dltdv] cameras`` and,
        when ``[dltdv] image_height_px`` is given, is converted from the lower-left pixel
        origin like the trial's ``xypts.csv`` (coefficients computed from lower-left pixels
        are lower-left too). ``calibration.json`` is mocap's own, upper-left, and is read as is.

        ``[dltdv] camera_profile`` (an easyWand / DLTdv8 profile, :mod:`mocap.io.camera_profile`)
        gives each camera a :class:`ProfileLens`, line *n* for the calibration's *n*-th camera:
        the observed pixels are undistorted with it before the DLT, as DLTdv8 does. The profile
        is in the pixel origin of the trial's points: with ``[dltdv] image_height_px`` (DLTdv7 /
        easyWand, lower-left) it is flipped with them (:meth:`CameraProfile.flipped`); a DLTdv8
        project is upper-left, points and profile, and sets no ``image_height_px``.
        """
        cams = cls.load(cfg.calibration, camera_names=cfg.dltdv_cameras, image_height_px=cfg.image_height_px)
        profile = getattr(cfg, "camera_profile", None)
        if profile is None:
            return cams
        from mocap.io.camera_profile import read_camera_profile

        profiles = read_camera_profile(profile)
        if cfg.image_height_px is not None:
            profiles = tuple(p.flipped(cfg.image_height_px) for p in profiles)
        try:
            return cams.with_profiles([(p.camera_matrix(), p.distortion()) for p in profiles])
        except MocapValueError as exc:
            raise InputFileError(profile, f"{exc} (calibration {cfg.calibration})") from None

    def save(self, path, **extra) -> None:
        """Write ``calibration.json`` atomically (``extra``: top-level quality figures)."""
        from mocap.io.calibration import write_calibration_json

        write_calibration_json(path, self.to_dict(**extra))

    def with_profiles(self, lenses) -> "CameraSet":
        """These DLT cameras with a lens profile each (DLTdv8's undistort-then-DLT).

        Parameters
        ----------
        lenses : sequence of (K (3, 3), dist (5,)) or ProfileLens, one per camera, in order

        Raises
        ------
        MocapValueError
            A count that differs from the cameras', or a camera that already models its
            lens (Brown): its observations would be undistorted twice.
        """
        lenses = list(lenses)
        if len(lenses) != len(self.names):
            raise MocapValueError(f"{len(lenses)} camera profile(s) for {len(self.names)} cameras "
                                  f"({', '.join(self.names)}): one line per camera, in the calibration's order")
        brown = [n for n, x in zip(self.names, self.lenses) if isinstance(x, BrownCamera)]
        if brown:
            raise MocapValueError(f"camera {brown[0]!r} already models its lens (model 'brown'); a camera profile "
                                  "would undistort its pixels twice: use DLT coefficients with a profile, or the "
                                  "Brown calibration alone")
        made = tuple(x if isinstance(x, ProfileLens) else ProfileLens(*x) for x in lenses)
        return CameraSet(self.names, self.dlt, self.info, made)

    def dltdv_export(self, *, image_height_px: float | None = None) -> tuple:
        """DLT coefficients of the undistorted cameras and the lens each needs, for DLTdv8 / easyWand.

        A Brown camera gives its pinhole's DLT ``K [R | t]`` and its ``K`` and distortion; a
        DLT camera with a lens profile its DLT and the profile; a plain DLT camera its DLT
        and the ``K`` of its decomposition (skew dropped) with no distortion.

        Parameters
        ----------
        image_height_px : float, optional
            Convert the coefficients to a lower-left pixel origin. The lenses are returned
            upper-left (mocap's origin); :func:`mocap.pipeline.steps_camera.export_dltdv` flips
            the profile it writes with the coefficients.

        Returns
        -------
        dlt : ndarray, shape (C, 11)
        lenses : list of (K (3, 3), dist (5,))
        """
        lenses = []
        for L, lens in zip(self.dlt, self.lenses):
            if lens is None:
                K = decompose_dlt(L).K.copy()
                K[0, 1] = 0.0
                lenses.append((K, np.zeros(5)))
            else:
                lenses.append((np.array(lens.K), np.array(lens.dist)))
        dlt = self.dlt if image_height_px is None else flip_image_origin(self.dlt, image_height_px)
        return dlt, lenses

    def dltdv_coefficients(self, *, image_height_px: float | None = None) -> np.ndarray:
        """DLT parameters (C, 11), converted to a lower-left pixel origin when ``image_height_px`` is given.

        Raises
        ------
        MocapValueError
            When a camera has lens distortion, which DLTdv/Argus coefficients cannot carry.
        """
        bent = [n for n, lens in zip(self.names, self.lenses) if lens is not None and lens.has_distortion]
        if bent:
            raise MocapValueError(f"camera {bent[0]!r} has lens distortion, which DLTdv/Argus coefficients alone "
                                  "cannot represent; export them with a camera profile (dltdv_export), or "
                                  "calibrate with --model dlt")
        return self.dlt if image_height_px is None else flip_image_origin(self.dlt, image_height_px)

    @classmethod
    def from_dict(cls, data: dict) -> "CameraSet":
        """Inverse of :meth:`to_dict`; raises MocapValueError naming the bad field."""
        if not isinstance(data, dict):
            raise MocapValueError("calibration: expected a JSON object")
        fmt = data.get("format", CALIBRATION_FORMAT)
        if fmt not in (CALIBRATION_FORMAT, "dltdv"):
            raise MocapValueError(f"calibration: field 'format' is {fmt!r}, expected {CALIBRATION_FORMAT!r}")
        cams = data.get("cameras")
        if not isinstance(cams, list) or not cams:
            raise MocapValueError("calibration: field 'cameras' must be a non-empty list")
        names, dlts, infos, lenses = [], [], [], []
        for i, cam in enumerate(cams):
            model = cam.get("model", "dlt") if isinstance(cam, dict) else "dlt"
            if model not in ("dlt", "brown"):
                raise MocapValueError(f"calibration: field 'cameras[{i}].model' is {model!r}, "
                                      "expected 'dlt' or 'brown'")
            if model == "brown" and isinstance(cam, dict) and "name" in cam:
                lens = BrownCamera.from_dict(cam, where=f"calibration: field 'cameras[{i}]'")
                lenses.append(lens)
                dlts.append(lens.pinhole_dlt())
                names.append(str(cam["name"]))
                infos.append({k: v for k, v in cam.items() if k not in ("name", "dlt", "model", "K", "distortion",
                                                                          "R", "t_m")})
                continue
            lenses.append(ProfileLens.from_dict(cam["lens_profile"], where=f"calibration: field 'cameras[{i}]"
                                                                            ".lens_profile'")
                          if isinstance(cam, dict) and "lens_profile" in cam else None)
            if not isinstance(cam, dict) or "name" not in cam or "dlt" not in cam:
                raise MocapValueError(f"calibration: field 'cameras[{i}]' needs 'name' and 'dlt'")
            dlt = cam["dlt"]
            if not isinstance(dlt, list) or len(dlt) != 11:
                raise MocapValueError(f"calibration: field 'cameras[{i}].dlt' must be a list of 11 numbers")
            try:
                dlts.append([float(x) for x in dlt])
            except (TypeError, ValueError):
                raise MocapValueError(f"calibration: field 'cameras[{i}].dlt' must be a list of 11 numbers") from None
            names.append(str(cam["name"]))
            info = {k: v for k, v in cam.items() if k not in ("name", "dlt", "lens_profile")}
            infos.append(info)
        return cls(tuple(names), np.array(dlts), tuple(infos), tuple(lenses))
