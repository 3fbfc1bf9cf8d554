"""Matched-time conversion: an episode recorded at any rate, resampled onto the 30 Hz deployment grid.

The paper's horizon is H queries on the 30 Hz control grid (Experiments: 30 queries ≈ 1 s), and
"a matched-time conversion maps the source-grid horizon to the 30 Hz deployment grid" (text after
Eq. supervision). We resample whole episodes once, so that windows, execution history and the h_ep
prefix are all cut from one grid whose tick is the deployment tick.

For deployment tick k at time t_k = k / f_dst and source position u_k = t_k f_src:

- images, state and phase label take the nearest previous source frame ⌊u_k⌋: that is what a
  30 Hz controller sees when the cameras and state run faster (the latest frame), and a phase label
  must never be invented between two frames;
- the arm attractor pose (action 0:6) is interpolated between frames ⌊u_k⌋ and ⌊u_k⌋+1: position
  linearly, orientation along the SO(3) geodesic R_a Exp(λ Log(R_a⁻¹ R_b)); at integer rate ratios
  (60 → 30 Hz) λ = 0 and this is plain decimation;
- the gripper command (action 6) takes the nearest previous frame, because it is a discrete
  open/close event tied to the phase labels.
"""

from __future__ import annotations

import numpy as np
from mink.lie import SO3

from tract_core.data.episode import Episode

DEPLOYMENT_FPS = 30.0
_EPS = 1e-9


def _slerp_rotvec(r_a: np.ndarray, r_b: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """Geodesic interpolation of rotation vectors that share the reference frame R_ref."""
    out = np.empty_like(r_a)
    for i in range(len(r_a)):
        A = SO3.exp(r_a[i].astype(np.float64))
        B = SO3.exp(r_b[i].astype(np.float64))
        out[i] = (A @ SO3.exp(lam[i] * (A.inverse() @ B).log())).log()
    return out


def to_deployment_grid(ep: Episode, src_fps: float, dst_fps: float = DEPLOYMENT_FPS) -> Episode:
    """Resample ``ep`` from ``src_fps`` onto the ``dst_fps`` grid (identity when the rates match)."""
    if src_fps <= 0 or dst_fps <= 0:
        raise ValueError("frame rates must be positive")
    if abs(src_fps - dst_fps) < 1e-6:
        return ep
    T = len(ep)
    n = int(np.floor((T - 1) / src_fps * dst_fps + _EPS)) + 1
    u = np.arange(n) * (src_fps / dst_fps)
    i0 = np.minimum(np.floor(u + _EPS).astype(np.int64), T - 1)
    i1 = np.minimum(i0 + 1, T - 1)
    lam = np.clip(u - i0, 0.0, 1.0)
    a0, a1 = ep.action[i0], ep.action[i1]
    action = np.empty((n, ep.action.shape[1]), dtype=np.float32)
    action[:, 0:3] = a0[:, 0:3] + lam[:, None] * (a1[:, 0:3] - a0[:, 0:3])
    moving = lam > _EPS
    action[:, 3:6] = a0[:, 3:6]
    if moving.any():
        action[moving, 3:6] = _slerp_rotvec(a0[moving, 3:6], a1[moving, 3:6], lam[moving])
    action[:, 6] = a0[:, 6]
    return Episode(
        images={k: v[i0] for k, v in ep.images.items()},
        state=ep.state[i0],
        action=action,
        phase=ep.phase[i0],
        task=ep.task,
        meta={**ep.meta, "source_fps": float(src_fps), "fps": float(dst_fps)},
    )
