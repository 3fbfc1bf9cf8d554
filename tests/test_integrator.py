import dataclasses
import json

import numpy as np
import pytest

from tract_core.integrator import (
    Ack,
    Context,
    FitOptions,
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


def x_action(x: float, angle: float) -> np.ndarray:
    """At x along world x, turned by ``angle`` about world x (= the body x of the pad-down pose), so
    translation and rotation are parallel and δ_σ splits exactly into the two blocks."""
    return np.array([x, 0.0, 0.0, angle, 0.0, 0.0, 0.5])


@pytest.mark.parametrize(
    ("moved", "turned"),
    [(0.001, -0.002), (-0.0005, 0.005)],
    ids=["translation-forward-rotation-back", "rotation-forward-translation-back"],
)
def test_a_block_moving_against_its_intent_adds_no_speed_recovery(moved, turned):
    # The intent translates 2 mm and turns 0.01 rad per tick; the tool makes partial progress on one
    # block and moves backwards on the other. Eq. (10)'s [·]_+ drops the backward block from R_t.
    theta_p, theta_w, turn = 0.1, 0.2, 0.01
    cfg = config(phases=tuple(PhaseParams(theta_p=theta_p, theta_w=theta_w) for _ in range(6)))
    integ = ResponseDeficitIntegrator(cfg)
    te = x_action(0.01, 0.0)
    raw = RawChunk(np.stack([x_action(j * STEP, j * turn) for j in range(H)]), 1, KAPPA)
    start, now = action_to_pose(x_action(0.0, 0.0))[0], action_to_pose(x_action(moved, turned))[0]
    integ.step(tick=0, context=KAPPA, te_action=te, real_prev=None, real_now=start, raw_chunk=None, ack=None)
    out = integ.step(
        tick=1,
        context=KAPPA,
        te_action=te,
        real_prev=start,
        real_now=now,
        raw_chunk=raw,
        ack=Ack(KAPPA, 0, 1, True),
    )
    # The TE command stands still and one tick of motion spans no subspace, so d_t = unit(u_t).
    u = np.array([STEP / SIGMA[0], turn / SIGMA[3]])  # σ units per tick, one entry per block
    y = np.array([moved / SIGMA[0], turned / SIGMA[3]])
    w_bar = u**2 / (u @ u)
    rho = (y @ u) / (u @ u)
    V = FPS * np.array([moved, turned])  # m/s, rad/s along each block's intent
    r_t = w_bar @ (np.maximum(V, 0.0) / [theta_p, theta_w])
    e_tilde = (1.0 - rho) * (1.0 - r_t)
    assert 0.0 < rho < 1.0 and 0.0 < r_t < 1.0
    # Without the clamp the backward block would lower R and raise ẽ by at least 0.04.
    unclamped = (1.0 - rho) * (1.0 - w_bar @ (V / [theta_p, theta_w]))
    assert unclamped - e_tilde > 0.04
    assert out.event is None
    assert out.rho == pytest.approx(rho, rel=1e-9) and out.e_resp == pytest.approx(1.0 - rho, rel=1e-9)
    assert np.isclose(out.R, r_t, rtol=1e-9, atol=0.0)
    assert out.e_tilde == pytest.approx(e_tilde, rel=1e-9)
    assert out.s == pytest.approx(cfg.alpha(KAPPA.phase) * e_tilde, rel=1e-9)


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
    states = np.zeros((len(actions), 13))  # never in contact: every phase ends up inactive
    template = config()
    cfg = fit_integrator_params(
        actions, states, np.array(phases), np.array(episodes), fps, template=template
    ).config
    assert cfg.sigma == pytest.approx(np.maximum(actions[:, :6].std(axis=0), [1e-3] * 3 + [1e-2] * 3))
    assert cfg.phases[0].theta_p == pytest.approx(0.05)
    assert cfg.phases[0].theta_w == template.phases[0].theta_w  # no rotation in phase 0
    assert cfg.phases[1].theta_p == pytest.approx(0.01)
    assert cfg.phases[1].theta_w == pytest.approx(0.25)
    # The jumps across the phase and episode boundaries are not demonstration speeds.
    assert cfg.phases[2].theta_p == pytest.approx(0.5 * 0.045)
    assert cfg.phases[5] == dataclasses.replace(template.phases[5], active=False)
    assert IntegratorConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


PRESS = np.array([0.0, 0.0, 0.012])  # the attractor sits below the board top: no lead along the motion
WIPE_DIR = np.array([0.6, 0.8, 0.0])


def line(n: int, start: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    return start + np.arange(n)[:, None] / FPS * velocity


def demo(segments) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One episode from (phase, attractor [n, 3], TCP [n, 3], contact force [n] in N) segments."""
    actions = np.concatenate(
        [np.c_[att, np.zeros((len(att), 3)), np.ones(len(att))] for _, att, _, _ in segments]
    )
    states = np.zeros((len(actions), 13))
    states[:, :3] = np.concatenate([tcp for _, _, tcp, _ in segments])
    states[:, 11] = np.concatenate([np.broadcast_to(f, len(att)) for _, att, _, f in segments])
    phases = np.concatenate([np.full(len(att), c) for c, att, _, _ in segments])
    return actions, states, phases, np.zeros(len(actions), dtype=int)


def wiping_demo(wipe_lead: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """P2 moves in free space; P3 wipes in contact, trailed by ``wipe_lead`` [100] along WIPE_DIR,
    then pauses in contact 10 cm behind its attractor (not a push: the attractor stands still);
    P4 presses without moving; P5 moves and touches the holder on its first 20 of 50 frames."""
    p2 = line(40, np.array([0.3, 0.0, 0.2]), np.array([0.1, 0.0, 0.0]))
    wipe = line(101, np.array([0.4, -0.1, 0.05]), 0.1 * WIPE_DIR)
    pause = np.repeat(wipe[-1:], 24, axis=0)
    p4 = np.repeat(pause[-1:], 30, axis=0)
    p5 = line(50, np.array([0.5, 0.2, 0.1]), np.array([0.0, 0.05, 0.0]))
    return demo(
        [
            (2, p2, p2 - 0.012 * np.array([1.0, 0.0, 0.0]), 0.5),
            (3, wipe[:-1], wipe[:-1] - wipe_lead[:, None] * WIPE_DIR + PRESS, 15.0),
            (3, pause, pause - 0.1 * WIPE_DIR + PRESS, 15.0),
            (4, p4, p4 + PRESS, 15.0),
            (5, p5, p5 - 0.01 * np.array([0.0, 1.0, 0.0]), np.r_[np.full(20, 15.0), np.zeros(30)]),
        ]
    )


# Lead 12 mm on most wiping frames, 30 mm on every tenth (a push of 18 mm beyond the usual lead)
# and one 50 mm spike, which the 0.95 quantile ignores.
PUSHING = np.where(np.arange(100) % 10 == 0, 0.03, 0.012)
PUSHING[55] = 0.05


def test_fit_activates_only_contact_driven_phases_and_sizes_g_p_from_the_push():
    template = config()
    fit = fit_integrator_params(*wiping_demo(PUSHING), template=template)
    cfg = fit.config
    assert [p.active for p in cfg.phases] == [False, False, False, True, False, False]
    report = [(p.pairs, p.contact_moving_fraction) for p in fit.phases]
    # P3: 99 wiping pairs, the one into the pause (the attractor still moves) and 23 paused pairs.
    assert report == [
        (0, 0.0),
        (0, 0.0),
        (39, 0.0),
        (123, pytest.approx(100 / 123)),
        (29, 0.0),
        (49, 20 / 49),
    ]
    p3 = fit.phases[3]
    assert p3.lead_median == pytest.approx(0.012, abs=1e-12)  # the paused frames' 10 cm do not count
    assert p3.lead_quantile == pytest.approx(0.03, abs=1e-12)
    assert cfg.phases[3].g_p == pytest.approx(0.018, abs=1e-12)
    assert cfg.phases[3].g_w == template.phases[3].g_w
    assert fit.phases[5].lead_median == pytest.approx(0.01, abs=1e-12)
    for c in (0, 1, 2, 4, 5):
        assert not cfg.phases[c].active and cfg.phases[c].g_p == template.phases[c].g_p
    assert json.loads(json.dumps(fit.report()))["phases"][3]["lead_quantile"] == pytest.approx(0.03)
    assert IntegratorConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    # A higher activation bar switches P3 off; a template that switches P3 off keeps it off.
    strict = fit_integrator_params(*wiping_demo(PUSHING), options=FitOptions(active_fraction=0.9))
    vetoed = fit_integrator_params(
        *wiping_demo(PUSHING), template=config(phases=tuple(PhaseParams(active=c != 3) for c in range(6)))
    )
    assert not strict.config.phases[3].active and not vetoed.config.phases[3].active


def test_fitted_g_p_is_floored_and_capped():
    steady = fit_integrator_params(*wiping_demo(np.full(100, 0.012)))  # no push beyond the usual lead
    assert steady.phases[3].lead_quantile - steady.phases[3].lead_median == pytest.approx(0.0, abs=1e-12)
    assert steady.config.phases[3].g_p == 0.005
    capped = fit_integrator_params(*wiping_demo(PUSHING), options=FitOptions(g_p_range=(0.005, 0.01)))
    assert capped.config.phases[3].g_p == 0.01


def test_a_fitted_inactive_phase_never_corrects():
    cfg = fit_integrator_params(*wiping_demo(PUSHING)).config
    place = dataclasses.replace(KAPPA, phase=5)
    loop = Loop(ResponseDeficitIntegrator(cfg))
    outs = [loop.step(0.01 * E, np.zeros(3), ctx=place), *stalled_ticks(loop, 30, ctx=place)]
    assert {o.event for o in outs} == {"inactive"}
    assert all(np.array_equal(o.command, action(0.01 * E)) and not o.delta_xi.any() for o in outs)
    # The same stall while wiping (P3) is corrected with the fitted g_p.
    loop = Loop(ResponseDeficitIntegrator(cfg))
    loop.step(0.01 * E, np.zeros(3))
    last = stalled_ticks(loop, 30)[-1]
    assert last.s > 0.5
    assert last.command[:3] - 0.01 * E == pytest.approx(last.s * 0.018 * E, abs=1e-12)
