"""The RCM frame of a set-up (default_rcm_frame) and how well the data fix a fitted one (rcm_frame_spread)."""

import math

import numpy as np
import pytest
from helpers import rx, ry
from scipy.spatial.transform import Rotation

from mocap import robot as rcm


@pytest.mark.parametrize("up", [(0, 0, 1), (0, 1, 0), (0, 0, 2.5), (1, 1, 1), (0.1, -0.2, 0.97)])
def test_default_frame_is_a_rotation_with_z_down_and_x_horizontal(up):
    R = rcm.default_rcm_frame(up)
    rcm.validate_rotation(R, atol=1e-12)
    u = np.asarray(up, float) / np.linalg.norm(up)
    np.testing.assert_allclose(R[:, 2], -u, atol=1e-12)          # z_C down into the patient
    assert abs(R[:, 0] @ u) < 1e-12                                # first joint axis parallel to the ground


def test_default_frame_for_z_up_and_its_zero_pose():
    R = rcm.default_rcm_frame()
    np.testing.assert_array_equal(R, [[1, 0, 0], [0, -1, 0], [0, 0, -1]])
    # zero pose: straight down; phi1 > 0 tilts the tip towards +y, phi2 > 0 towards +x (docs/equations.md §f.1)
    _, u = rcm.forward_kinematics([0.0, 0.2, 0.0], [0.0, 0.0, 0.2], 0.1, trocar_m=np.zeros(3), R_lab_rcm=R)
    np.testing.assert_allclose(u[0], [0, 0, -1], atol=1e-15)
    assert u[1, 1] > 0 and abs(u[1, 0]) < 1e-15 and u[2, 0] > 0 and abs(u[2, 1]) < 1e-15


def test_default_frame_does_not_depend_on_the_motion():
    """It takes no data at all; the data frame of the same motions differs from trial to trial."""
    rng = np.random.default_rng(5)
    frames = []
    for _ in range(3):                                  # three 'trials' about a mean 3 deg off vertical
        tilt = Rotation.from_rotvec(rng.normal(size=3) * np.radians(3) / math.sqrt(3)).as_matrix()
        a, b = rng.uniform(-0.4, 0.4, (2, 300))
        u = np.array([tilt @ rx(x) @ ry(y) @ [0, 0, -1.0] for x, y in zip(a, b)])
        frames.append(rcm.rcm_frame_from_data(u))
    x_az = [math.degrees(math.atan2(R[1, 0], R[0, 0])) for R in frames]
    assert np.ptp(x_az) > 20                              # the fitted first axis swings
    R0 = rcm.default_rcm_frame()
    assert all(np.array_equal(rcm.default_rcm_frame(), R0) for _ in frames)


def test_rotation_angle():
    R = Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix()
    assert rcm.rotation_angle_deg(np.eye(3), R) == pytest.approx(math.degrees(math.sqrt(0.14)), rel=1e-9)
    assert rcm.rotation_angle_deg(R, R) == pytest.approx(0.0, abs=1e-6)


def _swing(rng, base, T, amp_rad):
    a, b = rng.uniform(-amp_rad, amp_rad, (2, T))
    return np.array([base @ rx(x) @ ry(y) @ [0, 0, -1.0] for x, y in zip(a, b)])


def test_spread_large_when_the_mean_shaft_is_near_vertical():
    rng = np.random.default_rng(7)
    base = Rotation.from_rotvec([np.radians(2.0), 0, 0]).as_matrix()        # 2 deg off vertical
    u = _swing(rng, base, 800, np.radians(20))
    s = rcm.rcm_frame_spread(u)
    assert s["n_blocks"] == rcm.rcm.FRAME_SPREAD_BLOCKS and len(s["block_angles_deg"]) == s["n_blocks"]
    assert s["tilt_deg"] < 5
    assert s["sd_deg"] > 5 * s["threshold_deg"]


def test_spread_small_for_a_steady_tilted_tool():
    rng = np.random.default_rng(8)
    base = Rotation.from_rotvec([np.radians(45.0), 0, 0]).as_matrix()       # 45 deg off vertical
    u = _swing(rng, base, 800, np.radians(1.0))
    s = rcm.rcm_frame_spread(u)
    assert 40 < s["tilt_deg"] < 50
    assert s["sd_deg"] < s["threshold_deg"]
    # the standard error follows the blocks: sqrt(sum theta^2 / (K (K - 1)))
    K, th = s["n_blocks"], s["block_angles_deg"]
    assert s["sd_deg"] == pytest.approx(math.sqrt(np.sum(th**2) / (K * (K - 1))))


def test_spread_of_too_few_directions_is_unknown():
    s = rcm.rcm_frame_spread(np.tile([0.1, 0.0, -1.0], (15, 1)))
    assert s["sd_deg"] is None and s["n_blocks"] == 0


def test_the_synthetic_sessions_frame_is_the_default():
    """mocap synth writes its truth in the frame a session without session.toml gets."""
    from mocap.synth.lab import SESSION_FRAME

    np.testing.assert_array_equal(np.array(SESSION_FRAME), rcm.default_rcm_frame())
