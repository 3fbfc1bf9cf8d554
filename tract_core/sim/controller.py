"""Cartesian impedance control of the Panda at 1 kHz (the paper's low-level controller).

    τ = b(q, q̇) + Jᵀ F + (I − Jᵀ J̄ᵀ) τ₀,      clipped to the Franka torque limits
    F = −K e − D J q̇,   e = [x − x_d ; Log(R R_dᵀ)]  (SE(3) pose error of the TCP site, world frame)
    τ₀ = K_n (q_n − q) − D_n q̇,   J̄ᵀ = Λ J M⁻¹,  Λ⁻¹ = J M⁻¹ Jᵀ  (dynamically consistent nullspace)

b = qfrc_bias compensates gravity and Coriolis/centrifugal torques. The controller is the hot
path of the simulator (it runs every 1 ms step), so every buffer is preallocated and the maths is a
handful of MuJoCo C calls and small numpy products. Call :meth:`apply` between ``mj_step1`` and
``mj_step2`` so that kinematics, M and b belong to the state being integrated.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from tract_core.sim.scene import FINGER_OPEN, HOME_Q, TORQUE_LIMITS, SceneIds


@dataclass(frozen=True)
class ImpedanceGains:
    """Gains of the TCP spring-damper and the posture term.

    Translational stiffness 1000 N/m gives ~15 N normal force for a 1.5 cm attractor depth below the
    board, and a Coulomb lag μ·F_n/K of 4.5 mm at μ = 0.3. Damping is 2·sqrt(K·m) for an apparent
    mass m of 2.5 kg (translation) and 0.04 kg m² (rotation), i.e. about critical.
    """

    k_pos: float = 1000.0  # [N/m]
    k_rot: float = 60.0  # [N m/rad]
    d_pos: float = 2.0 * np.sqrt(1000.0 * 2.5)  # [N s/m]
    d_rot: float = 2.0 * np.sqrt(60.0 * 0.04)  # [N m s/rad]
    k_null: float = 10.0  # [N m/rad]
    d_null: float = 2.0  # [N m s/rad]
    lambda_reg: float = 1e-4  # Tikhonov term on Λ⁻¹ near singular poses


class ImpedanceController:
    """Tracks an attractor pose (position + wxyz quaternion) with the TCP site; drives the fingers."""

    def __init__(self, model: mujoco.MjModel, ids: SceneIds, gains: ImpedanceGains | None = None) -> None:
        self.model = model
        self.ids = ids
        self.gains = g = gains or ImpedanceGains()
        nv = model.nv
        self._arm = slice(int(ids.arm_dof[0]), int(ids.arm_dof[-1]) + 1)
        self._qarm = slice(int(ids.arm_qpos[0]), int(ids.arm_qpos[-1]) + 1)
        if not (
            np.array_equal(ids.arm_dof, np.arange(7) + self._arm.start)
            and np.array_equal(ids.arm_qpos, np.arange(7) + self._qarm.start)
        ):
            raise ValueError("arm joints must be contiguous")
        self._K = np.array([g.k_pos] * 3 + [g.k_rot] * 3)
        self._D = np.array([g.d_pos] * 3 + [g.d_rot] * 3)
        self._jac = np.zeros((6, nv))
        self._jac_minv = np.zeros((6, nv))
        self._tau0 = np.zeros(nv)
        self._quat = np.zeros(4)
        self._err = np.zeros(6)
        self._rot = np.zeros(3)
        self._force = np.zeros(6)
        self._lam_inv = np.zeros((6, 6))
        self._z = np.zeros(6)
        self._reg = g.lambda_reg * np.eye(6)
        self.target_pos = np.zeros(3)
        self.target_quat = np.array([1.0, 0.0, 0.0, 0.0])
        self._target_mat = np.eye(3)
        self.q_null = HOME_Q.copy()
        self.gripper = 0.0
        self.tau = np.zeros(len(TORQUE_LIMITS))
        self.saturated = False  # whether the last command hit a torque limit

    def set_target(self, pos: np.ndarray, quat: np.ndarray, gripper: float) -> None:
        self.target_pos[:] = pos
        self.target_quat[:] = quat
        mujoco.mju_quat2Mat(self._target_mat.reshape(-1), self.target_quat)
        self.gripper = float(np.clip(gripper, 0.0, 1.0))

    def apply(self, data: mujoco.MjData) -> None:
        """Write arm torques and finger set-points into ``data.ctrl``."""
        m, ids, a, g = self.model, self.ids, self._arm, self.gains
        jac, err, qvel = self._jac, self._err, data.qvel
        mujoco.mj_jacSite(m, data, jac[:3], jac[3:], ids.tcp_site)
        np.subtract(data.site_xpos[ids.tcp_site], self.target_pos, out=err[:3])
        mujoco.mju_mat2Quat(self._quat, data.site_xmat[ids.tcp_site])
        mujoco.mju_subQuat(self._rot, self._quat, self.target_quat)  # Log(R_dᵀ R), desired frame
        np.dot(self._target_mat, self._rot, out=err[3:])  # -> world frame
        force = self._force
        np.dot(jac, qvel, out=force)
        force *= self._D
        force += self._K * err
        force *= -1.0
        tau0 = self._tau0
        tau0[a] = g.k_null * (self.q_null - data.qpos[self._qarm]) - g.d_null * qvel[a]
        mujoco.mj_solveM(m, data, self._jac_minv, jac)  # rows of J M⁻¹
        lam_inv = self._lam_inv
        np.dot(self._jac_minv, jac.T, out=lam_inv)
        lam_inv += self._reg
        mujoco.mju_cholFactor(lam_inv, 0.0)
        mujoco.mju_cholSolve(self._z, lam_inv, self._jac_minv @ tau0)  # z = Λ J M⁻¹ τ₀ = J̄ᵀ τ₀
        tau = data.qfrc_bias[a] + jac[:, a].T @ (force - self._z) + tau0[a]
        np.minimum(tau, TORQUE_LIMITS, out=self.tau)
        np.maximum(self.tau, -TORQUE_LIMITS, out=self.tau)
        self.saturated = bool((self.tau != tau).any())
        data.ctrl[:7] = self.tau
        data.ctrl[7:9] = FINGER_OPEN * (1.0 - self.gripper)
