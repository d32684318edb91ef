"""Reading points2d.csv through integer codes keeps pandas' answers: duplicates, frame jumps, names."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from mocap.core.errors import InputFileError
from mocap.core.types import observations_from_long
from mocap.io.points2d import read_points2d
from mocap.io.tables import MAX_FRAME_JUMP, check_frame_jumps, first_duplicate


def pandas_first_duplicate(df, keys):
    """The reference: pandas' duplicated (keep="first"), rows numbered from 2."""
    later = df.duplicated(subset=keys, keep="first").to_numpy()
    if not later.any():
        return None
    i = int(np.flatnonzero(later)[0])
    rows = list(df[keys].itertuples(index=False))

    def same(a, b):
        return all(x == y or (pd.isna(x) and pd.isna(y)) for x, y in zip(a, b))

    return i + 2, next(j for j in range(i) if same(rows[j], rows[i])) + 2


def long_table(rng, n_frames=300, *, shuffle=False):
    cams, marks = ["cam10", "cam2", "cam1"], ["T2", "T1", "tip"]
    f, c, m = (a.ravel() for a in np.meshgrid(np.arange(n_frames), cams, marks, indexing="ij"))
    df = pd.DataFrame({"frame": f, "camera": c, "marker": m, "u_px": rng.random(f.size), "v_px": rng.random(f.size)})
    return df.sample(frac=1.0, random_state=int(rng.integers(1 << 31))).reset_index(drop=True) if shuffle else df


@pytest.mark.parametrize("shuffle", [False, True])
@pytest.mark.parametrize("as_category", [False, True])
def test_first_duplicate_matches_pandas(shuffle, as_category):
    rng = np.random.default_rng(3)
    for trial in range(20):
        df = long_table(rng, shuffle=shuffle)
        if trial % 5:                                   # none, one or several repeats of earlier rows
            picks = rng.integers(0, len(df), int(rng.integers(1, 4)))
            df = pd.concat([df, df.iloc[picks]]).sample(frac=1.0, random_state=trial).reset_index(drop=True)
        if as_category:
            df = df.astype({"camera": "category", "marker": "category"})
        keys = ["frame", "camera", "marker"]
        assert first_duplicate(df, keys) == pandas_first_duplicate(df, keys)


def test_first_duplicate_with_missing_and_wide_keys():
    df = pd.DataFrame({"frame": [10**15, 5, 10**15, 5, 7], "marker": ["a", None, "a", None, "b"],
                       "x": [np.nan, 1.0, np.nan, 2.0, np.nan]})
    assert first_duplicate(df, ["frame", "marker"]) == pandas_first_duplicate(df, ["frame", "marker"]) == (4, 2)
    assert first_duplicate(df, ["x"]) == (4, 2)                    # NaN equals NaN, as in pandas
    assert first_duplicate(df, ["frame", "x"]) == (4, 2)
    assert first_duplicate(df.iloc[:2], ["frame"]) is None


def test_frame_jumps_in_and_out_of_order_name_the_same_row(tmp_path):
    frames = np.array([0, 0, 1, 2, 2, 3, 3 + MAX_FRAME_JUMP + 1, 3 + MAX_FRAME_JUMP + 1, 3 + MAX_FRAME_JUMP + 2])
    with pytest.raises(InputFileError) as ordered:
        check_frame_jumps(tmp_path / "p.csv", frames)
    assert "row 8" in str(ordered.value) and f"a jump of {MAX_FRAME_JUMP + 1} frames" in str(ordered.value)
    with pytest.raises(InputFileError) as shuffled:
        check_frame_jumps(tmp_path / "p.csv", frames[[6, 0, 2, 1, 3, 7, 4, 5, 8]])
    assert "row 2" in str(shuffled.value) and f"frame {3 + MAX_FRAME_JUMP + 1} follows frame 3" in str(shuffled.value)
    check_frame_jumps(tmp_path / "p.csv", np.array([5, 3, 4, 3 + MAX_FRAME_JUMP]))   # a jump of exactly the limit
    check_frame_jumps(tmp_path / "p.csv", np.array([7]))


def test_read_points2d_names_in_file_order_and_stripped(tmp_path):
    rng = np.random.default_rng(5)
    df = long_table(rng, 50, shuffle=True)
    df.loc[::7, "marker"] = " " + df.loc[::7, "marker"] + "  "   # padded copies of the same names
    path = tmp_path / "points2d.csv"
    df.to_csv(path, index=False)
    obs = read_points2d(path, require_frame=True)
    names = [s.strip() for s in df["marker"]]
    ref = observations_from_long(df["frame"], df["camera"], names, df["u_px"], df["v_px"])
    assert obs.cameras == ref.cameras == tuple(pd.unique(df["camera"]))
    assert obs.markers == ref.markers == tuple(pd.unique(pd.Series(names)))
    assert np.array_equal(obs.frames, ref.frames) and np.array_equal(obs.uv, ref.uv, equal_nan=True)


def test_read_points2d_refuses_empty_names_and_stripped_duplicates(tmp_path):
    path = tmp_path / "points2d.csv"
    path.write_text("frame,camera,marker,u_px,v_px\n0,cam1,T1,1,2\n0,cam1,T2,1,2\n0,cam2,   ,1,2\n")
    with pytest.raises(InputFileError, match="row 4.*marker.*empty value, expected a name"):
        read_points2d(path)
    path.write_text("frame,camera,marker,u_px,v_px\n0,cam1,T1,1,2\n1,cam1,T1,1,2\n0, cam1 ,T1 ,3,4\n")
    with pytest.raises(InputFileError, match="row 4.*marker.*duplicate observation .* as row 2"):
        read_points2d(path)


def test_files_with_and_without_spaces_parse_as_with_skipinitialspace(tmp_path):
    from mocap.io.tables import read_csv_checked

    kw = dict(dtype={"name": str}, skipinitialspace=True, keep_default_na=True, na_values=["", "NaN", "nan", "NA"])
    for i, text in enumerate(["name,x\nT1,1.5\n\"a,b\",-2\nNA,3\n",            # no space: read without the option
                              "name, x\nT1, 1.5\n \"a,b\",  -2\n NA,3\n"]):  # spaces before values and quotes
        path = tmp_path / f"t{i}.csv"
        path.write_text(text)
        got = read_csv_checked(path, required=["x"], numeric=["x"])
        ref = pd.read_csv(path, **kw)
        ref.columns = [c.strip() for c in ref.columns]
        assert got["x"].tolist() == ref["x"].tolist() == [1.5, -2.0, 3.0]
        assert got["name"].tolist()[:2] == ref["name"].tolist()[:2] == ["T1", "a,b"] and got["name"].isna().iloc[2]
