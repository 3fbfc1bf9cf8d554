import numpy as np
from mink.lie import SE3

from tract_core.spaces import (
    ACTION_DIM,
    R_REF,
    STATE_DIM,
    action_to_pose,
    matrix_from_rotvec,
    pose_to_action,
    rotvec_from_matrix,
)


def test_dims():
    assert STATE_DIM == 13 and ACTION_DIM == 7


def test_reference_orientation_points_tcp_down():
    assert np.allclose(R_REF @ np.array([0, 0, 1.0]), [0, 0, -1.0])
    assert np.allclose(rotvec_from_matrix(R_REF), 0.0)


def test_rotvec_round_trip_random():
    rng = np.random.default_rng(0)
    for _ in range(50):
        r = rng.normal(size=3)
        r *= rng.uniform(0, 3.0) / np.linalg.norm(r)
        assert np.allclose(rotvec_from_matrix(matrix_from_rotvec(r)), r, atol=1e-9)


def test_action_pose_round_trip():
    rng = np.random.default_rng(1)
    for _ in range(20):
        T = SE3.sample_uniform()
        a = pose_to_action(T, float(rng.uniform()))
        T2, g = action_to_pose(a)
        assert np.allclose(T2.as_matrix(), T.as_matrix(), atol=1e-9)
        assert g == a[6]
