import dataclasses
import json

import numpy as np
import pytest

from tract_core.integrator import (
    Ack,
    Context,
    IntegratorConfig,
    PhaseParams,
    RawChunk,
    ResponseDeficitIntegrator,
    fit_integrator_params,
)
from tract_core.spaces import action_to_pose

SIGMA = (0.05, 0.05, 0.05, 0.2, 0.2, 0.2)
KAPPA = Context(phase=3, transition_seq=2, epoch=0)
FPS = 30.0
H = 30
E = np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)  # world-frame intent direction (the body y axis is flipped)
STEP = 0.002  # intended motion per tick [m], 6 cm/s


def config(**kw) -> IntegratorConfig:
    return IntegratorConfig(sigma=SIGMA, **kw)


def action(p: np.ndarray, gripper: float = 0.5) -> np.ndarray:
    return np.array([*p, 0.0, 0.0, 0.0, gripper])


def pose(p: np.ndarray):
    return action_to_pose(action(p))[0]


def raw_chunk(start: np.ndarray, direction: np.ndarray, tick: int, ctx: Context = KAPPA, step=STEP):
    return RawChunk(np.stack([action(start + j * step * direction) for j in range(H)]), tick, ctx)


class Loop:
    """Drives an integrator tick by tick: remembers the last realised pose and acknowledges the
    previous tick's command under a chosen context."""

    def __init__(self, integrator: ResponseDeficitIntegrator) -> None:
        self.integrator = integrator
        self.tick = 0
        self.real_prev: np.ndarray | None = None

    def step(self, te, real, raw=None, ctx=KAPPA, ack_ctx=None, applied=True, gripper=0.5):
        t = self.tick
        ack = None if self.real_prev is None else Ack(ack_ctx or ctx, t - 1, t, applied)
        out = self.integrator.step(
            tick=t,
            context=ctx,
            te_action=action(te, gripper),
            real_prev=None if self.real_prev is None else pose(self.real_prev),
            real_now=pose(real),
            raw_chunk=raw,
            ack=ack,
        )
        self.real_prev = np.array(real)
        self.tick += 1
        return out


def stalled_ticks(loop: Loop, n: int, offset=0.01, ctx=KAPPA, **kw):
    """The plant is stuck at the origin; the policy commands a lead of ``offset`` and moves along E."""
    real = np.zeros(3)
    te = real + offset * E
    return [loop.step(te, real, raw=raw_chunk(te, E, loop.tick, ctx), ctx=ctx, **kw) for _ in range(n)]


def test_s_rises_with_the_configured_rise_time():
    cfg = config()
    loop = Loop(ResponseDeficitIntegrator(cfg))
    first = loop.step(0.01 * E, np.zeros(3))
    assert first.event == "ack" and first.s == 0.0  # no acknowledged command yet
    out = stalled_ticks(loop, 60)
    alpha = 1.0 - np.exp(-1.0 / (FPS * cfg.phases[KAPPA.phase].tau_rise))
    for n, o in enumerate(out, start=1):
        assert o.event is None and o.rho == 0.0 and o.e_tilde == 1.0
        assert o.s == pytest.approx(1.0 - (1.0 - alpha) ** n, rel=1e-12)
    # The correction is s g_p along the world-frame intent, written through the body frame.
    last = out[-1]
    moved = last.command[:3] - (0.01 * E)
    assert moved == pytest.approx(last.s * cfg.phases[3].g_p * E, abs=1e-12)
    assert last.command[3:6] == pytest.approx(np.zeros(3), abs=1e-12)


def test_other_rise_time_other_curve():
    phases = tuple(PhaseParams(tau_rise=0.1) for _ in range(6))
    loop = Loop(ResponseDeficitIntegrator(config(phases=phases)))
    loop.step(0.01 * E, np.zeros(3))
    out = stalled_ticks(loop, 10)
    alpha = 1.0 - np.exp(-1.0 / (FPS * 0.1))
    assert [o.s for o in out] == pytest.approx([1.0 - (1.0 - alpha) ** n for n in range(1, 11)], rel=1e-12)


def coulomb_run(integrate: bool, ticks: int = 120) -> tuple[float, list]:
    """A friction plant along E: impedance K, static/kinetic friction F_s > K * lead > F_k.

    The imitation policy leads the realised pose by 1 cm and intends 2 mm per tick. Without help the
    spring force (10 N) never breaks static friction (15 N)."""
    K, F_s, F_k, lead, vmax = 1000.0, 15.0, 8.0, 0.01, 0.003
    phases = tuple(PhaseParams(active=integrate) for _ in range(6))
    loop = Loop(ResponseDeficitIntegrator(config(phases=phases)))
    x, moving, outs = 0.0, False, []
    for _ in range(ticks):
        te = (x + lead) * E
        out = loop.step(te, x * E, raw=raw_chunk(te, E, loop.tick))
        outs.append(out)
        force = K * (float(out.command[:3] @ E) - x)
        moving = force > (F_k if moving else F_s)
        if moving:
            x += min(force / K - F_k / K, vmax)
    return x, outs


def test_integrator_breaks_a_friction_stall_and_then_decays():
    x_off, _ = coulomb_run(integrate=False)
    x_on, outs = coulomb_run(integrate=True)
    assert x_off == 0.0
    assert x_on > 0.1  # the attractor moved the tool on along the intent
    s = np.array([o.s for o in outs])
    peak = int(s.argmax())
    assert 0 < peak < 20 and s[peak] > 0.25
    # Once the tool slides at the intended speed, ρ recovers and s decays back towards 0.
    assert s[-1] < 0.02
    assert any(o.event == "decay" for o in outs[peak:])


def test_confirmed_recovery_decays_s_at_the_decay_time_constant():
    cfg = config(recovery_ticks=3)
    loop = Loop(ResponseDeficitIntegrator(cfg))
    loop.step(0.01 * E, np.zeros(3))
    stalled_ticks(loop, 30)
    s0 = loop.integrator.s
    alpha, decay = cfg.alpha(3), np.exp(-1.0 / (FPS * cfg.phases[3].tau_decay))
    # Recovery: the tool now follows the intent exactly (ρ = 1, speed 6 cm/s > θ_p, so ẽ = 0).
    x = np.zeros(3)
    expected, outs = s0, []
    for n in range(1, 11):
        x = x + STEP * E
        te = x + 0.01 * E
        outs.append(loop.step(te, x, raw=raw_chunk(te, E, loop.tick)))
        expected = (1.0 - alpha) * expected * (decay if n >= 3 else 1.0)
        assert outs[-1].rho == pytest.approx(1.0) and outs[-1].e_tilde == 0.0
        assert outs[-1].s == pytest.approx(expected, rel=1e-9)
    assert [o.event for o in outs[:3]] == [None, None, "decay"]


def test_directional_speed_recovery_suppresses_accumulation():
    cfg = config()
    theta_p = cfg.phases[3].theta_p
    for speed, e_tilde in [(0.001, 0.0), (0.0003, None)]:
        loop = Loop(ResponseDeficitIntegrator(cfg))
        x = np.zeros(3)
        loop.step(x + 0.01 * E, x)
        x = x + speed * E
        out = loop.step(x + 0.01 * E, x, raw=raw_chunk(x + 0.01 * E, E, loop.tick))
        rho = speed / STEP
        r = speed * FPS / theta_p
        assert out.rho == pytest.approx(rho) and np.isclose(out.R, r, rtol=1e-9, atol=0.0)
        expected = e_tilde if e_tilde is not None else (1.0 - rho) * (1.0 - r)
        assert out.e_tilde == pytest.approx(expected)


def test_context_change_resets():
    loop = Loop(ResponseDeficitIntegrator(config()))
    loop.step(0.01 * E, np.zeros(3))
    assert stalled_ticks(loop, 20)[-1].s > 0.5
    for ctx in (
        dataclasses.replace(KAPPA, transition_seq=3),
        dataclasses.replace(KAPPA, epoch=1, transition_seq=3),
    ):
        out = stalled_ticks(loop, 1, ctx=ctx)[0]
        assert out.event == "context" and out.s == 0.0
        assert np.array_equal(out.command, action(0.01 * E)) and not out.delta_xi.any()
    # The first tick in the new context integrates from zero again.
    ctx = dataclasses.replace(KAPPA, epoch=1, transition_seq=3)
    assert stalled_ticks(loop, 1, ctx=ctx)[0].s == pytest.approx(config().alpha(3))


def test_ineligible_ack_resets():
    for kw in ({"applied": False}, {"ack_ctx": dataclasses.replace(KAPPA, transition_seq=1)}):
        loop = Loop(ResponseDeficitIntegrator(config()))
        loop.step(0.01 * E, np.zeros(3))
        stalled_ticks(loop, 10)
        out = stalled_ticks(loop, 1, **kw)[0]
        assert out.event == "ack" and out.s == 0.0
    # A response measured before (or without) the acknowledged command is not eligible either.
    integ = ResponseDeficitIntegrator(config())
    out = integ.step(
        tick=5,
        context=KAPPA,
        te_action=action(0.01 * E),
        real_prev=pose(np.zeros(3)),
        real_now=pose(np.zeros(3)),
        raw_chunk=raw_chunk(0.01 * E, E, 5),
        ack=Ack(KAPPA, command_tick=5, response_tick=5, applied=True),
    )
    assert out.event == "ack"


def test_never_acts_on_a_reversed_intent():
    loop = Loop(ResponseDeficitIntegrator(config()))
    loop.step(0.01 * E, np.zeros(3))
    assert stalled_ticks(loop, 20)[-1].s > 0.5
    te = 0.01 * E
    out = loop.step(te, np.zeros(3), raw=raw_chunk(te, -E, loop.tick))
    assert out.event == "reversal" and out.s == 0.0 and np.array_equal(out.command, action(te))


def test_never_acts_against_the_executed_trend():
    # The TE command advances along +E while the fresh raw chunk points back along -E.
    loop = Loop(ResponseDeficitIntegrator(config()))
    outs = []
    for t in range(30):
        te = 0.01 * E + t * STEP * E
        outs.append(loop.step(te, np.zeros(3), raw=raw_chunk(te, -E, t)))
    assert all(o.s == 0.0 for o in outs)
    assert {o.event for o in outs[2:]} == {"reversal"}


def test_never_acts_on_a_stale_intent():
    # The plant is stalled and the TE command is still; the only motion intent is a raw chunk that
    # is stale: generated under an older transition, or too many ticks ago.
    old = dataclasses.replace(KAPPA, transition_seq=1)
    for make in (lambda t: raw_chunk(0.01 * E, E, t, ctx=old), lambda t: raw_chunk(0.01 * E, E, t - 1)):
        loop = Loop(ResponseDeficitIntegrator(config()))
        outs = [loop.step(0.01 * E, np.zeros(3), raw=make(t)) for t in range(30)]
        assert all(o.s == 0.0 and np.array_equal(o.command, action(0.01 * E)) for o in outs)
        assert {o.event for o in outs[1:]} == {"intent"}


def test_falls_back_to_the_te_trend_without_a_raw_path():
    loop = Loop(ResponseDeficitIntegrator(config()))
    outs = []
    for t in range(20):
        outs.append(loop.step(0.01 * E + t * STEP * E, np.zeros(3)))
    # A constant TE velocity makes the trend exactly that per-tick increment (σ units).
    expected = np.zeros(6)
    expected[:3] = STEP * np.array([E[0], -E[1], -E[2]]) / np.array(SIGMA[:3])  # body frame of R_ref
    assert loop.integrator.trend == pytest.approx(expected, abs=1e-12)
    assert outs[-1].u == pytest.approx(expected, abs=1e-12)
    assert outs[-1].s > 0.5


def test_insufficient_intent_and_inactive_phase_reset():
    loop = Loop(ResponseDeficitIntegrator(config()))
    outs = [loop.step(0.01 * E, np.zeros(3), raw=raw_chunk(0.01 * E, E, t, step=0.0)) for t in range(10)]
    assert {o.event for o in outs[1:]} == {"intent"} and all(o.s == 0.0 for o in outs)
    phases = tuple(PhaseParams(active=c != 3) for c in range(6))
    loop = Loop(ResponseDeficitIntegrator(config(phases=phases)))
    outs = stalled_ticks(loop, 10)
    assert {o.event for o in outs} == {"inactive"} and all(o.s == 0.0 for o in outs)


def test_translation_into_a_constraint_is_projected_out():
    # First the tool wipes freely in the board plane (world x and y), then the intent also presses
    # down (world -z) while the tool is stalled.
    loop = Loop(ResponseDeficitIntegrator(config()))
    x = np.zeros(3)
    for t in range(120):
        direction = np.array([np.cos(t / 10), np.sin(t / 10), 0.0])
        x = x + STEP * direction
        loop.step(x + 0.01 * direction, x, raw=raw_chunk(x + 0.01 * direction, direction, t))
    press = np.array([1.0, 0.0, -0.5]) / np.linalg.norm([1.0, 0.0, -0.5])
    te = x + 0.01 * E
    out = None
    for _ in range(20):
        out = loop.step(te, x, raw=raw_chunk(te, press, loop.tick))
    assert out.s > 0.3
    correction = out.command[:3] - te
    assert abs(correction[2]) < 1e-3 * np.linalg.norm(correction)
    assert correction[0] > 0.0 and abs(correction[1]) < 1e-3 * np.linalg.norm(correction)
    # With no motion history there is no subspace, and the pressing component is kept.
    loop = Loop(ResponseDeficitIntegrator(config()))
    loop.step(te, x)
    out = [loop.step(te, x, raw=raw_chunk(te, press, loop.tick)) for _ in range(20)][-1]
    correction = out.command[:3] - te
    assert correction == pytest.approx(out.s * 0.02 * press, abs=1e-12)


def test_gripper_is_never_touched():
    rng = np.random.default_rng(1)
    loop = Loop(ResponseDeficitIntegrator(config()))
    for _ in range(40):
        g = float(np.float32(rng.random()))
        out = stalled_ticks(loop, 1, gripper=g)[0]
        assert out.command[6] == g
    assert loop.integrator.s > 0.5  # ... while the arm correction is active


def test_config_round_trips_through_json():
    cfg = config(lookahead=7, phases=tuple(PhaseParams(g_p=0.01 * c, active=c > 1) for c in range(6)))
    back = IntegratorConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert back == cfg
    with pytest.raises(ValueError):
        IntegratorConfig.from_dict({"gain": 1.0})


def test_fit_estimates_sigma_and_phase_speed_thresholds():
    fps = 30.0
    frames, phases, episodes = [], [], []

    def add(episode, phase, start, velocity, omega, n):
        for i in range(n):
            t = i / fps
            frames.append([*(start + velocity * t), 0.0, 0.0, omega * t, 1.0])
            phases.append(phase)
            episodes.append(episode)

    add(0, 0, np.zeros(3), np.array([0.1, 0.0, 0.0]), 0.0, 20)  # phase 0: 0.1 m/s, no rotation
    add(0, 1, np.ones(3), np.array([0.0, 0.02, 0.0]), 0.5, 20)  # phase 1: 0.02 m/s, 0.5 rad/s
    add(0, 2, np.zeros(3), np.array([0.03, 0.0, 0.0]), 0.0, 2)  # phase 2: one pair at 0.03 m/s ...
    add(1, 2, np.full(3, 5.0), np.array([0.06, 0.0, 0.0]), 0.0, 2)  # ... and one at 0.06 m/s
    actions = np.array(frames)
    template = config()
    cfg = fit_integrator_params(actions, np.array(phases), np.array(episodes), fps, template=template)
    assert cfg.sigma == pytest.approx(np.maximum(actions[:, :6].std(axis=0), [1e-3] * 3 + [1e-2] * 3))
    assert cfg.phases[0].theta_p == pytest.approx(0.05)
    assert cfg.phases[0].theta_w == template.phases[0].theta_w  # no rotation in phase 0
    assert cfg.phases[1].theta_p == pytest.approx(0.01)
    assert cfg.phases[1].theta_w == pytest.approx(0.25)
    # The jumps across the phase and episode boundaries are not demonstration speeds.
    assert cfg.phases[2].theta_p == pytest.approx(0.5 * 0.045)
    assert cfg.phases[5] == template.phases[5]
    assert IntegratorConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
