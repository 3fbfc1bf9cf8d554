import json

import numpy as np
import pytest

from tract_core.sim.controller import ImpedanceGains
from tract_core.sim.expert import ExpertConfig
from tract_core.sim.friction import CONDITIONS, PHYSICS_CONDITIONS, FrictionConfig, sample_friction
from tract_core.sim.scene import SceneConfig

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


def _in(lo_hi: tuple[float, float], v: float) -> bool:
    return lo_hi[0] <= v <= lo_hi[1]


def test_sampling_is_seeded_and_json():
    a = sample_friction("perturbed", np.random.default_rng(3))
    b = sample_friction("perturbed", np.random.default_rng(3))
    c = sample_friction("perturbed", np.random.default_rng(4))
    assert a == b and a != c
    assert json.loads(json.dumps(a)) == a
    with pytest.raises(ValueError):
        sample_friction("icy", np.random.default_rng(0))


def test_sampled_ranges():
    """Benchmark v2: a 0.30 board with one sticky spot (nominal), a slower board with 2-4 larger spots
    (perturbed), and the top of the perturbed ranges."""
    cfg = FrictionConfig()
    assert cfg.nominal_mu == 0.30 and cfg.perturbed_mu == (0.40, 0.55) and cfg.patch_mu == (0.9, 1.2)
    assert cfg.patch_half[1] <= SceneConfig().patch_max_half
    counts = {"nominal": set(), "perturbed": set()}
    for seed in range(40):
        for cond in ("nominal", "perturbed"):
            s = sample_friction(cond, np.random.default_rng(seed))
            assert s["condition"] == cond
            counts[cond].add(len(s["patches"]))
            half = cfg.nominal_patch_half if cond == "nominal" else cfg.patch_half
            for p in s["patches"]:
                assert _in(cfg.patch_mu, p["mu"]) and _in(half, p["half"])
                assert all(abs(v) <= cfg.patch_region for v in p["center"])
            if cond == "nominal":
                assert s["board_mu"] == 0.30
            else:
                assert _in(cfg.perturbed_mu, s["board_mu"])
    assert counts == {"nominal": {1}, "perturbed": {2, 3, 4}}
    top = sample_friction("top", np.random.default_rng(0))
    assert top["board_mu"] == 0.55 and len(top["patches"]) == 4
    assert all(p["half"] == 0.04 and p["mu"] == 1.2 for p in top["patches"])
    assert "top" in PHYSICS_CONDITIONS and CONDITIONS == ("nominal", "perturbed")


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


@pytest.mark.parametrize("mu", FrictionConfig().patch_mu)
def test_a_push_gets_the_pad_over_a_sticky_spot(pressed_env, mu):
    """The premise of the v2 ranges: on a sticky spot the expert's led pad stops (lead < μ F_n / K),
    and its push (lead + push_max) gets it through."""
    c = ExpertConfig()
    led, fn = _drag(pressed_env, _board(mu), c.lead[0])
    assert c.lead[0] < mu * fn / K and abs(led) < 1.5e-3
    pushed, _ = _drag(pressed_env, _board(mu), c.lead[0] + c.push_max)
    assert pushed > 0.01 and pushed == pytest.approx(c.lead[0] + c.push_max - mu * fn / K, abs=4e-3)


def test_pad_mu_reads_the_surface_under_the_pad(pressed_env):
    """``info["pad_mu"]`` is Σ μ_i N_i / Σ N_i over the pad's contacts: the board's μ on the bare
    board, between the board's and the spot's on a sticky spot, None once the pad is lifted."""
    env, z, info = pressed_env(_board(0.3))
    assert info["pad_mu"] == pytest.approx(0.3, abs=1e-9)
    for _ in range(30):
        _, _, _, _, info = env.step(np.r_[0.55, 0.10, z + 0.05, 0.0, 0.0, 0.0, 1.0])
    assert info["contact_force"] == 0.0 and info["pad_mu"] is None


@pytest.mark.parametrize("half", [0.02, 0.04])
def test_a_sticky_spot_carries_about_half_the_pad_load_whatever_its_size(pressed_env, half):
    """The pad (10 x 7 cm) is larger than every spot (4-8 cm), so it touches the board and the spot at
    once. MuJoCo gives each of the two flush geoms its own contact points at equal depth, so the spot
    carries about half the normal force whether it covers 23 % or 91 % of the pad: μ under the pad
    is near the mean of the two, not area-weighted (docs/task.md, "Friction model")."""
    spot = {
        "condition": "test",
        "board_mu": 0.45,
        "patches": [{"center": [0.0, 0.0], "half": half, "mu": 1.0}],
    }
    _, _, info = pressed_env(spot)
    assert info["pad_mu"] == pytest.approx((0.45 + 1.0) / 2, abs=0.05)
    # raised 0.3 mm (the `tract bench contact --spot-raise` diagnostic), it carries more of the load
    _, _, info = pressed_env(spot, scene=SceneConfig(patch_raise=0.0003))
    assert 0.8 < info["pad_mu"] < 1.0
