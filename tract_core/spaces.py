"""The observation state and action vectors shared by the sim, the data, the policies and the runtime.

State (13-D Cartesian robot state, the paper leaves its content open; our choice):

    0:3   end-effector (TCP) position in the robot base frame [m]
    3:6   end-effector orientation as a rotation vector relative to the pad-down reference
          R_ref, i.e. log(R_ref^T R_ee)^∨ [rad]; near zero for the working pose, so it has no
          ±π wrap in normal use
    6:9   end-effector linear velocity in the base frame [m/s]
    9:12  external contact force on the tool and hand, base frame [N] (what a Franka's
          O_F_ext_hat_K estimates; here summed from MuJoCo contacts)
    12    gripper opening, finger separation [m]

Action (7-D, the arm attractor pose plus the gripper command):

    0:3   attractor position in the base frame [m]
    3:6   attractor orientation, rotation vector relative to R_ref (same convention as the state)
    6     gripper command in [0, 1]: 0 open, 1 closed
"""

from __future__ import annotations

import numpy as np
from mink.lie import SE3, SO3

STATE_NAMES: tuple[str, ...] = (
    "ee_x",
    "ee_y",
    "ee_z",
    "ee_rx",
    "ee_ry",
    "ee_rz",
    "ee_vx",
    "ee_vy",
    "ee_vz",
    "f_x",
    "f_y",
    "f_z",
    "gripper_width",
)
ACTION_NAMES: tuple[str, ...] = ("att_x", "att_y", "att_z", "att_rx", "att_ry", "att_rz", "gripper")
STATE_DIM = len(STATE_NAMES)
ACTION_DIM = len(ACTION_NAMES)

# Pad-down reference orientation: the TCP z-axis points along world -z (a rotation of π about x).
R_REF: np.ndarray = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
_SO3_REF = SO3.from_matrix(R_REF)


def rotvec_from_matrix(R: np.ndarray) -> np.ndarray:
    """log(R_ref^T R)^∨: orientation relative to the pad-down reference."""
    return (_SO3_REF.inverse() @ SO3.from_matrix(np.asarray(R, dtype=float))).log()


def matrix_from_rotvec(r: np.ndarray) -> np.ndarray:
    """R_ref Exp(r): inverse of :func:`rotvec_from_matrix`."""
    return (_SO3_REF @ SO3.exp(np.asarray(r, dtype=float))).as_matrix()


def action_to_pose(action: np.ndarray) -> tuple[SE3, float]:
    """Split a 7-D action into the attractor pose T (base frame) and the gripper command."""
    a = np.asarray(action, dtype=float)
    T = SE3.from_rotation_and_translation(SO3.from_matrix(matrix_from_rotvec(a[3:6])), a[0:3])
    return T, float(a[6])


def pose_to_action(T: SE3, gripper: float) -> np.ndarray:
    """Inverse of :func:`action_to_pose`."""
    out = np.empty(ACTION_DIM)
    out[0:3] = T.translation()
    out[3:6] = rotvec_from_matrix(T.rotation().as_matrix())
    out[6] = gripper
    return out
