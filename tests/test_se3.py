import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from mink.lie import SE3, SO3

from tract_core import se3
from tract_core.spaces import R_REF, action_to_pose

finite = st.floats(-1.0, 1.0, allow_nan=False)
vec3 = st.tuples(finite, finite, finite).map(np.array)
# Log is the inverse of Exp only below a half turn (mink's SO3.log also maps an exact half turn, w = 0,
# to zero), so rotations keep |w| away from 0.
quat = (
    st.tuples(finite, finite, finite, finite)
    .map(np.array)
    .filter(lambda q: np.linalg.norm(q) > 0.1 and abs(q[0]) > 1e-6 * np.linalg.norm(q))
)


def pose(t: np.ndarray, q: np.ndarray) -> SE3:
    return SE3.from_rotation_and_translation(SO3(wxyz=q / np.linalg.norm(q)), t)


# mink's SE3.exp takes V = R below a 1e-5 rad rotation, which is off by ~θ|v|/2 (< 1e-5 here).
def close(T_a: SE3, T_b: SE3, tol: float = 1e-5) -> bool:
    return np.allclose(T_a.as_matrix(), T_b.as_matrix(), atol=tol)


@settings(max_examples=300, deadline=None)
@given(vec3, quat)
def test_exp_of_log_is_identity(t, q):
    T = pose(t, q)
    assert close(se3.exp(se3.log(T)), T)


@settings(max_examples=300, deadline=None)
@given(vec3, vec3.filter(lambda w: np.linalg.norm(w) < 3.0))
def test_log_of_exp_is_identity(v, w):
    xi = np.concatenate([v, w])
    assert np.allclose(se3.log(se3.exp(xi)), xi, atol=1e-5)


@settings(max_examples=300, deadline=None)
@given(vec3, quat, vec3, quat, st.tuples(*[st.floats(0.01, 2.0)] * 6).map(np.array))
def test_delta_sigma_recovers_the_relative_pose(t_a, q_a, t_b, q_b, sigma):
    T_a, T_b = pose(t_a, q_a), pose(t_b, q_b)
    d = se3.delta_sigma(T_a, T_b, sigma)
    # T_a Exp(δ_σ ⊙ σ) lands on T_b, and δ_σ ⊙ σ is the matrix logarithm of T_a⁻¹ T_b.
    assert close(se3.apply_body_twist(T_a, d * sigma), T_b)
    assert np.allclose(se3.delta_sigma(T_a, T_a, sigma), 0.0)


def test_delta_sigma_is_a_body_frame_twist():
    # T_a is rotated 90° about z: a world +y step is a body +x step, so δ_σ's v is (+1 / σ_x, 0, 0).
    T_a = SE3.from_rotation_and_translation(SO3.from_z_radians(np.pi / 2), np.array([1.0, 2.0, 3.0]))
    T_b = SE3.from_rotation_and_translation(SO3.from_z_radians(np.pi / 2), np.array([1.0, 2.5, 3.0]))
    sigma = np.array([0.25, 1.0, 1.0, 1.0, 1.0, 1.0])
    assert np.allclose(se3.delta_sigma(T_a, T_b, sigma), [2.0, 0, 0, 0, 0, 0], atol=1e-12)
    # A pure 0.3 rad turn about the body z axis, divided by σ_ωz = 0.1.
    T_c = T_a @ SE3.from_rotation(SO3.from_z_radians(0.3))
    sigma = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 0.1])
    assert np.allclose(se3.delta_sigma(T_a, T_c, sigma), [0, 0, 0, 0, 0, 3.0], atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(vec3, quat, st.floats(0.0, 1.0))
def test_pos_wxyz_and_action_round_trip(t, q, g):
    T = pose(t, q)
    # The action's rotation vector is taken relative to the pad-down reference; same domain limit.
    assume(abs((SO3.from_matrix(R_REF).inverse() @ T.rotation()).wxyz[0]) > 1e-3)
    p = se3.pos_wxyz_from_pose(T)
    assert close(se3.pose_from_pos_wxyz(p), T)
    a = se3.action_from_pos_wxyz(p, g)
    T_back, g_back = action_to_pose(a)
    assert close(T_back, T) and g_back == g
    # A quaternion and its negation are the same rotation.
    assert close(se3.pose_from_pos_wxyz(se3.pos_wxyz_from_action(a)), T)
