import json

import numpy as np
import pytest

from tract_core.sim.controller import ImpedanceGains
from tract_core.sim.friction import FrictionConfig, sample_friction

K = ImpedanceGains().k_pos


def _drag(pressed_env, surface: dict, dx: float) -> tuple[float, float]:
    """Press, ramp the attractor by dx along x over 1.5 s (quasi-static: a step would let the pad
    overshoot inside the friction dead band), hold 1 s; returns (pad displacement, normal force)."""
    env, z, info = pressed_env(surface)
    fn = info["contact_force"]
    x0 = env.pad_frame()[0][0]
    for k in range(75):
        env.step(np.r_[0.55 + dx * min(1.0, (k + 1) / 45), 0.10, z, 0.0, 0.0, 0.0, 1.0])
    return float(env.pad_frame()[0][0] - x0), fn


def _board(mu: float) -> dict:
    return {"condition": "test", "board_mu": mu, "patches": []}


def test_sampling_is_seeded_and_json():
    a = sample_friction("perturbed", np.random.default_rng(3))
    b = sample_friction("perturbed", np.random.default_rng(3))
    c = sample_friction("perturbed", np.random.default_rng(4))
    assert a == b and a != c
    assert json.loads(json.dumps(a)) == a
    cfg = FrictionConfig()
    assert cfg.perturbed_mu[0] <= a["board_mu"] <= cfg.perturbed_mu[1]
    assert cfg.n_patches[0] <= len(a["patches"]) <= cfg.n_patches[1]
    assert all(cfg.patch_mu[0] <= p["mu"] <= cfg.patch_mu[1] for p in a["patches"])
    assert sample_friction("nominal", np.random.default_rng(0)) == {
        "condition": "nominal",
        "board_mu": cfg.nominal_mu,
        "patches": [],
    }
    with pytest.raises(ValueError):
        sample_friction("icy", np.random.default_rng(0))


def test_stuck_tool_stays_stuck(pressed_env):
    """Coulomb: a 1 cm tangential attractor offset cannot beat μ F_n = 1.2 x ~15 N against K = 1000 N/m."""
    moved, fn = _drag(pressed_env, _board(1.2), 0.01)
    assert 10.0 < fn < 25.0
    assert 0.01 - 1.2 * fn / K < 0  # the prediction is a stall
    assert abs(moved) < 1.5e-3


def test_sliding_matches_coulomb_prediction(pressed_env):
    """Beyond the friction force the pad lags the attractor by μ F_n / K."""
    for mu, dx in ((1.2, 0.04), (0.3, 0.01)):
        moved, fn = _drag(pressed_env, _board(mu), dx)
        assert moved == pytest.approx(dx - mu * fn / K, abs=4e-3)


def test_patch_raises_friction(pressed_env):
    patch = {
        "condition": "test",
        "board_mu": 0.3,
        "patches": [{"center": [0.0, 0.0], "half": 0.04, "mu": 2.5}],
    }
    on_patch, _ = _drag(pressed_env, patch, 0.02)
    plain, _ = _drag(pressed_env, _board(0.3), 0.02)
    assert plain > 0.012 and on_patch < plain - 0.005
