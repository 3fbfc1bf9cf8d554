"""The control loop runs all six variants against the real MuJoCo scene with a stand-in policy."""

import dataclasses

import numpy as np
import pytest

from tract_core.policy.base import Chunk, PhaseEvidence
from tract_core.runtime import VARIANTS, ControlLoop, get_variant
from tract_core.sim.env import EnvConfig, WipeEnv
from tract_core.task_graph import WIPING_GRAPH

H = 30
TICKS = 45


class StandInPolicy:
    """Moves the attractor steadily towards a point; its raw phase follows a fixed schedule."""

    def __init__(self, uses_phase: bool, routed: bool, target=(0.45, 0.05, 0.30)) -> None:
        self.horizon, self.uses_phase, self.routed = H, uses_phase, routed
        self.target = np.asarray(target)
        self.chunks: list[np.ndarray] = []

    def reset(self) -> None:
        self.n = 0
        self.chunks.clear()

    def observe(self, obs, exec_history, prev_phase):
        assert exec_history.shape == (min(self.n, 10), 7)  # strictly past commands only
        self.state = np.asarray(obs["agent_pos"], dtype=float)
        self.n += 1
        if not self.uses_phase:
            return None
        scheduled = min(self.n // 8, 5)
        logits = np.full(6, -5.0)
        logits[scheduled] = 5.0
        advance = prev_phase is not None and scheduled > prev_phase
        return PhaseEvidence(logits, scheduled, 1.0 if advance else 0.0, 0.0)

    def generate(self, phase):
        p0 = self.state[0:3]
        step = self.target - p0
        step *= min(1.0, 0.01 / (np.linalg.norm(step) + 1e-12))
        j = np.arange(H)[:, None]
        actions = np.concatenate([p0 + j * step, np.tile(self.state[3:6], (H, 1)), np.zeros((H, 1))], axis=1)
        self.chunks.append(actions)
        if not self.routed:
            return Chunk(actions, None, None)
        pi = np.zeros(H + 1)
        pi[12], pi[H] = 0.7, 0.3
        return Chunk(actions, np.cumsum(pi)[:H], pi)


@pytest.fixture(scope="module")
def env():
    e = WipeEnv(EnvConfig(time_limit=TICKS + 5))
    yield e
    e.close()


@pytest.mark.parametrize("name", list(VARIANTS))
def test_variant_runs_with_valid_telemetry(env, name):
    v = get_variant(name)
    policy = StandInPolicy(v.uses_phase, v.routed)
    loop = ControlLoop(env, policy, v)
    loop.reset(seed=3)
    records = [loop.tick() for _ in range(TICKS)]
    assert [r.tick for r in records] == list(range(TICKS))
    q = 0
    for r, chunk in zip(records, policy.chunks, strict=True):
        assert r.variant == name and np.all(np.isfinite(r.command)) and np.all(np.isfinite(r.ee_pose))
        assert r.command[6] == r.policy_action[6]  # the gripper is never corrected
        assert set(r.images) == set(env.config.cameras)
        if v.uses_phase:
            assert r.raw_phase is not None and r.accepted_phase is not None
            if r.transition:
                q += 1
                # lineage was cleared: the fused action is this fresh chunk's own first query
                assert np.allclose(r.policy_action, chunk[0])
            assert r.transition_seq == q
        else:
            assert r.raw_phase is None and r.accepted_phase is None and r.transition_seq == 0
        if v.routed:
            assert r.gamma.shape == (H,) and np.all(np.diff(r.gamma) >= 0) and r.k_t == 12
        else:
            assert r.gamma is None
        if v.integrator:
            assert 0.0 <= r.s <= 1.0
        else:
            assert r.s is None and np.array_equal(r.command, r.policy_action)
    accepted = [r.accepted_phase for r in records]
    if v.phase == "chronological":
        assert WIPING_GRAPH.is_legal_sequence(accepted)
        assert accepted[-1] > 0  # the schedule's advance evidence was accepted
    if v.phase == "raw":
        assert accepted == [r.raw_phase for r in records]
    if name == "A0":
        # ACT's ungated ensemble: the second tick fuses two predictions with weights 1, e^-0.01
        w = np.exp(-0.01 * np.arange(2))
        expected = (w[0] * policy.chunks[0][1] + w[1] * policy.chunks[1][0]) / w.sum()
        assert np.allclose(records[1].policy_action, expected)


def test_tp_differs_from_tr_in_phase_authority_only():
    # Paper, Experiments: "T_P-T_R changes runtime authority on a frozen routed policy", so T_P
    # shares T_R's checkpoint and runs without the integrator.
    tp, tr = VARIANTS["TP"], VARIANTS["TR"]
    assert (tp.phase, tr.phase) == ("raw", "chronological")
    assert dataclasses.replace(tp, name=tr.name, phase=tr.phase) == tr


def test_policy_must_match_variant(env):
    with pytest.raises(ValueError, match="needs a 'tract' policy"):
        ControlLoop(env, StandInPolicy(uses_phase=True, routed=False), "TF")
    with pytest.raises(ValueError, match="unknown variant"):
        get_variant("T9")


def test_invalidate_bumps_epoch_and_clears_ensemble(env):
    policy = StandInPolicy(True, True)
    loop = ControlLoop(env, policy, "TF")
    loop.reset(seed=1)
    loop.tick()
    loop.invalidate()
    rec = loop.tick()
    assert rec.epoch == 1 and np.allclose(rec.policy_action, policy.chunks[-1][0])
