"""The dynamics figure: one column per joint, SD columns drawn as ±2σ bands (not as joints)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("matplotlib")


def _tables(with_sd: bool, n=500):
    rng = np.random.default_rng(1)
    t = np.arange(n) / 100.0
    tq = {"frame": np.arange(n), "time_s": t}
    mo = {"frame": np.arange(n), "time_s": t}
    for j, col in (("phi1", "tau_phi1_nm"), ("phi2", "tau_phi2_nm"), ("s3", "f_s3_n")):
        tq[col] = np.sin(t + len(j)) + 0.01 * rng.normal(size=n)
        tq[col.replace("_nm", "_gravity_nm") if col.endswith("_nm") else "f_s3_gravity_n"] = 0.5 * tq[col]
        mo[f"{j}_voltage_v"] = 3 * np.cos(t)
        mo[f"{j}_current_a"] = 0.2 * np.sin(2 * t)
        mo[f"{j}_saturated"] = np.zeros(n, int)
    if with_sd:
        for col in ("tau_phi1", "tau_phi2", "f_s3", "tau_phi1_gravity", "tau_phi2_gravity", "f_s3_gravity"):
            unit = "n" if col.startswith("f_") else "nm"
            tq[f"{col}_sd_{unit}"] = np.full(n, 0.05)
        for j in ("phi1", "phi2", "s3"):
            mo[f"{j}_voltage_sd_v"] = np.full(n, 0.3)
            mo[f"{j}_current_sd_a"] = np.full(n, 0.02)
    return pd.DataFrame(tq), pd.DataFrame(mo)


@pytest.mark.parametrize("with_sd", [False, True])
def test_one_column_per_joint_and_sd_bands(with_sd):
    from matplotlib.collections import PolyCollection

    from mocap.report.data import _Outputs
    from mocap.report.figures import _fig_dynamics

    tq, mo = _tables(with_sd)
    o = _Outputs(trial_dir=Path("."), out=Path("."), torques=tq, motors=mo)
    fig, caption = _fig_dynamics(o)
    axes = fig.axes
    assert len(axes) == 9                                      # 3 rows (load, voltage, current) x 3 joints
    assert [ax.get_title() for ax in axes[:3]] == ["phi1", "phi2", "s3"]
    for ax, (col, sd) in zip(axes[:3], (("tau_phi1_nm", 0.05), ("tau_phi2_nm", 0.05), ("f_s3_n", 0.05))):
        bands = [c for c in ax.collections if isinstance(c, PolyCollection) and c.get_alpha() == 0.25]
        assert len(bands) == (1 if with_sd else 0)
        if with_sd:                                            # the band spans the line ± 2 SD
            y = np.concatenate([p.vertices[:, 1] for p in bands[0].get_paths()])
            assert y.max() == pytest.approx(tq[col].max() + 2 * sd, abs=1e-9)
            assert y.min() == pytest.approx(tq[col].min() - 2 * sd, abs=1e-9)
    for ax in axes[3:]:                                        # voltage and current rows
        bands = [c for c in ax.collections if isinstance(c, PolyCollection) and c.get_alpha() == 0.25]
        assert len(bands) == (1 if with_sd else 0)
    assert ("±2σ" in caption) == with_sd
