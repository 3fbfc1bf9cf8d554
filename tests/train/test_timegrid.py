import numpy as np
from mink.lie import SO3
from synthetic_episodes import synthetic_episode, wiping_phases

from tract_core.train.timegrid import to_deployment_grid


def _frame_ids(ep):
    px = ep.images["external"][:, 0, 0].astype(np.int64)
    return px[:, 0] + 256 * px[:, 1]


def test_identity_at_30hz():
    ep = synthetic_episode(wiping_phases())
    assert to_deployment_grid(ep, 30.0) is ep


def test_60hz_is_exact_decimation():
    src = synthetic_episode(wiping_phases(scale=2), fps=60.0)
    out = to_deployment_grid(src, 60.0)
    T = len(src)
    assert len(out) == (T - 1) // 2 + 1
    k = np.arange(len(out))
    np.testing.assert_array_equal(_frame_ids(out), 2 * k)
    np.testing.assert_array_equal(out.phase, src.phase[2 * k])
    np.testing.assert_array_equal(out.state, src.state[2 * k])
    np.testing.assert_allclose(out.action, src.action[2 * k], atol=1e-6)
    # one deployment tick is 1/30 s: the clock in state[:, 0] advances by exactly that
    np.testing.assert_allclose(np.diff(out.state[:, 0]), 1 / 30, atol=1e-6)
    assert out.meta["source_fps"] == 60.0 and out.meta["fps"] == 30.0


def test_non_integer_ratio_interpolates_pose_and_holds_the_rest():
    src = synthetic_episode(wiping_phases(), fps=45.0)
    out = to_deployment_grid(src, 45.0)
    k = np.arange(len(out))
    u = k * 1.5
    prev = np.floor(u + 1e-9).astype(int)
    t = k / 30.0
    np.testing.assert_array_equal(_frame_ids(out), prev)  # latest frame, never a future one
    np.testing.assert_array_equal(out.phase, src.phase[prev])
    np.testing.assert_array_equal(out.action[:, 6], src.action[prev, 6])  # gripper is an event
    # x is linear in time, so linear interpolation recovers it at the 30 Hz instants
    np.testing.assert_allclose(out.action[:, 0], 0.4 + 0.1 * t, atol=1e-5)
    # the rotation about z is linear in time: the geodesic interpolation recovers the angle
    np.testing.assert_allclose(out.action[:, 5], 0.2 * t, atol=1e-5)
    # y = 0.05 sin t is curved: the chord error of linear interpolation is tiny but nonzero
    assert np.abs(out.action[:, 1] - 0.05 * np.sin(t)).max() < 1e-4


def test_rotation_interpolation_follows_the_geodesic():
    src = synthetic_episode([(0, 3)], fps=45.0)
    src.action[:, 3:6] = [[0.0, 0.0, 0.0], [0.3, 0.0, 0.4], [0.3, 0.0, 0.4]]
    out = to_deployment_grid(src, 45.0)
    # tick 1 sits at u = 1.5: halfway from frame 1 to 2 (equal), tick 0 at frame 0
    np.testing.assert_allclose(out.action[1, 3:6], [0.3, 0.0, 0.4], atol=1e-6)
    src.action[:, 3:6] = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.3, 0.0, 0.4]]
    mid = to_deployment_grid(src, 45.0).action[1, 3:6]
    expected = SO3.exp(0.5 * np.array([0.3, 0.0, 0.4])).log()
    np.testing.assert_allclose(mid, expected, atol=1e-6)
