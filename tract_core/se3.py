"""SE(3) helpers over ``mink.lie`` and the σ-normalised relative twist δ_σ (paper Sec. III-D).

Tangent vectors follow mink's order (vx, vy, vz, wx, wy, wz). ``log(T_a⁻¹ T_b)^∨`` is the body-frame
twist, expressed in T_a's frame, that carries T_a to T_b in unit time.

Two 7-D pose layouts meet here: the environment reports poses as position + quaternion (w, x, y, z),
while actions hold position + rotation vector relative to the pad-down reference plus the gripper
(``tract_core.spaces``, whose ``action_to_pose`` / ``pose_to_action`` do that conversion).
"""

from __future__ import annotations

import numpy as np
from mink.lie import SE3, SO3

from tract_core.spaces import action_to_pose, pose_to_action


def exp(xi: np.ndarray) -> SE3:
    """Exp: a 6-D twist (v, ω) to a pose."""
    return SE3.exp(np.asarray(xi, dtype=float))


def log(T: SE3) -> np.ndarray:
    """Log: a pose to its 6-D twist (v, ω); the inverse of :func:`exp` for rotation angles below π."""
    return T.log()


def relative_twist(T_a: SE3, T_b: SE3) -> np.ndarray:
    """log(T_a⁻¹ T_b)^∨: the body-frame twist from T_a to T_b."""
    return (T_a.inverse() @ T_b).log()


def delta_sigma(T_a: SE3, T_b: SE3, sigma: np.ndarray) -> np.ndarray:
    """δ_σ(T_a, T_b) = log(T_a⁻¹ T_b)^∨ ⊘ σ, with σ the 6-D pose part of the action std (Sec. III-D)."""
    return relative_twist(T_a, T_b) / np.asarray(sigma, dtype=float)


def apply_body_twist(T: SE3, xi: np.ndarray) -> SE3:
    """T Exp(ξ): move T by a twist expressed in its own (body) frame, as in Eq. (12)."""
    return T @ exp(xi)


def pose_from_pos_wxyz(p: np.ndarray) -> SE3:
    """A pose from the environment's 7-D layout: position then quaternion (w, x, y, z)."""
    p = np.asarray(p, dtype=float)
    return SE3.from_rotation_and_translation(SO3(wxyz=p[3:7]).normalize(), p[0:3])


def pos_wxyz_from_pose(T: SE3) -> np.ndarray:
    """Inverse of :func:`pose_from_pos_wxyz`."""
    return np.concatenate([T.translation(), T.rotation().wxyz])


def action_from_pos_wxyz(p: np.ndarray, gripper: float) -> np.ndarray:
    """The 7-D action (position, rotation vector w.r.t. the reference, gripper) of a pos + wxyz pose."""
    return pose_to_action(pose_from_pos_wxyz(p), gripper)


def pos_wxyz_from_action(action: np.ndarray) -> np.ndarray:
    """The pos + wxyz layout of a 7-D action's attractor pose (the gripper is dropped)."""
    return pos_wxyz_from_pose(action_to_pose(action)[0])
