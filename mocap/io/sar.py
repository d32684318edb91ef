"""SAR tables: identification samples and force trajectories (docs/formats.md).

Samples / trajectories: one row per pose, frame 0 of docs/equations.md §0 (Y up),
``ax_m,ay_m,az_m`` (A, the U-joint centre), ``bx_m,by_m,bz_m`` (B, the support) and
``fx_n,fy_n,fz_n`` (the force on the manipulator at A, i.e. the sensor reading converted
to that sign). Trajectories may add ``frame`` and ``time_s``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.types import SarSamples
from .tables import read_csv_checked

SAMPLE_COLUMNS = ("ax_m", "ay_m", "az_m", "bx_m", "by_m", "bz_m", "fx_n", "fy_n", "fz_n")


def read_sar_samples(path):
    """Read poses and forces.

    Returns
    -------
    SarSamples
        A tuple ``(A_m, B_m, F_A_n, extra)``: A, B (m) and F_A (N), shape (n, 3), frame 0;
        ``extra``, a DataFrame of the ``frame`` / ``time_s`` columns when present (else
        empty).
    """
    df = read_csv_checked(Path(path), required=list(SAMPLE_COLUMNS), numeric=list(SAMPLE_COLUMNS) + ["time_s"],
                          integer=["frame"], allow_empty_numeric=False, header=",".join(SAMPLE_COLUMNS))
    A = df[list(SAMPLE_COLUMNS[0:3])].to_numpy(float)
    B = df[list(SAMPLE_COLUMNS[3:6])].to_numpy(float)
    F = df[list(SAMPLE_COLUMNS[6:9])].to_numpy(float)
    return SarSamples(A, B, F, df[[c for c in ("frame", "time_s") if c in df.columns]])


def vector_columns(prefix: str, unit: str, values) -> dict:
    """``{prefix_x_unit: values[:, 0], ...}`` for an (n, 3) array."""
    values = np.asarray(values)
    return {f"{prefix}{a}_{unit}": values[:, i] for i, a in enumerate("xyz")}
