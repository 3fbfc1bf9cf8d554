"""TractPolicy: the run-time tick equals the training computation (h_ep carry, normalisation, z = 0)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tract_core.policy.base import Chunk, PhaseEvidence
from tract_core.policy.checkpoint import save_checkpoint
from tract_core.policy.config import PolicyConfig
from tract_core.policy.model import TractModel, build_model
from tract_core.policy.runtime_policy import TractPolicy, resolve_device
from tract_core.policy.synthetic import synthetic_episode

EPISODE = 1  # the toy episode with the P4 -> P2 re-wipe


def _model(cfg: PolicyConfig, arch: str, rework_evidence: str = "trunk") -> TractModel:
    torch.manual_seed(0)
    fields = {**cfg.to_dict(), "arch": arch, "rework_evidence": rework_evidence}
    return build_model(PolicyConfig.from_dict(fields)).eval()


def _raw_episode(cfg: PolicyConfig, length: int):
    """The toy episode in environment units, as the simulator would hand it over tick by tick."""
    return synthetic_episode(EPISODE, length, cfg.image_size, cfg.cameras)


def _obs(ep, cfg: PolicyConfig, t: int) -> dict:
    return {"pixels": {c: ep.images[c][t] for c in cfg.cameras}, "agent_pos": ep.state[t]}


@pytest.mark.parametrize(
    ("arch", "rework_evidence"),
    [("act_phase", "trunk"), ("flat", "trunk"), ("tract", "trunk"), ("tract", "ink")],
)
def test_run_time_evidence_equals_the_training_unroll_of_h_ep(
    arch: str, rework_evidence: str, toy_data
) -> None:
    data, cfg = toy_data
    model = _model(cfg, arch, rework_evidence)
    T = int(data.lengths[EPISODE])
    batch = data.batch(np.array([[EPISODE, 0]]), T, np.zeros(1, np.int64))
    with torch.no_grad():
        memory = model.encode(*(batch[k][0] for k in ("images", "state", "exec_hist", "exec_mask")))
        h_ep = model.phase_heads.episode(batch["ep_lowdim"], batch["ep_len"], T)[0]
        train = model.evidence(memory, h_ep, batch["prev_phase"][0], batch["images"][0], batch["state"][0])

    ep = _raw_episode(cfg, T)
    policy = TractPolicy(model, model.cfg, device="cpu")
    policy.reset()
    for t in range(T):
        ev = policy.observe(_obs(ep, cfg, t), ep.action[:t], int(batch["prev_phase"][0, t]))
        assert isinstance(ev, PhaseEvidence)
        np.testing.assert_allclose(ev.raw_logits, train.phase[t].numpy(), atol=2e-5, rtol=1e-5)
        assert ev.raw_phase == int(np.argmax(ev.raw_logits))
        assert ev.p_adv == pytest.approx(float(torch.sigmoid(train.advance[t])), abs=1e-5)
        assert ev.e_rw == pytest.approx(float(torch.sigmoid(train.rework[t])), abs=1e-5)
    # reset restarts h_ep: the first tick again gives the first tick's evidence
    policy.reset()
    again = policy.observe(_obs(ep, cfg, 0), ep.action[:0], int(batch["prev_phase"][0, 0]))
    np.testing.assert_allclose(again.raw_logits, train.phase[0].numpy(), atol=2e-5, rtol=1e-5)


def test_act_generates_with_zero_latent_and_never_runs_the_cvae(toy_data) -> None:
    data, cfg = toy_data
    model = _model(cfg, "act")
    calls: list[int] = []
    model.cvae.register_forward_hook(lambda *_: calls.append(1))
    t = 20
    ep = _raw_episode(cfg, int(data.lengths[EPISODE]))
    policy = TractPolicy(model, model.cfg, device="cpu")
    assert policy.observe(_obs(ep, cfg, t), ep.action[:t], None) is None
    chunk = policy.generate(None)
    assert calls == []

    batch = data.batch(np.array([[EPISODE, t]]), 1, np.zeros(1, np.int64))
    inputs = [batch[k][0] for k in ("images", "state", "exec_hist", "exec_mask")]
    with torch.no_grad():
        zero = model.decode(model.encode(*inputs, torch.zeros(1, cfg.latent_dim)), None).actions[0]
        other = model.decode(model.encode(*inputs, torch.ones(1, cfg.latent_dim)), None).actions[0]
    expected = model.norm.unaction(zero)
    expected[:, 6] = expected[:, 6].clamp(0, 1)
    np.testing.assert_allclose(chunk.actions, expected.double().numpy(), atol=1e-5)
    assert not torch.allclose(zero, other, atol=1e-3)  # the latent does matter, so z = 0 is a choice


@pytest.mark.parametrize("arch", ["act_phase", "flat", "tract"])
def test_chunk_is_in_environment_units_with_routing_fields_only_when_routed(arch: str, toy_data) -> None:
    data, cfg = toy_data
    model = _model(cfg, arch)
    t = 30
    ep = _raw_episode(cfg, int(data.lengths[EPISODE]))
    policy = TractPolicy(model, model.cfg, device="cpu")
    with pytest.raises(RuntimeError, match="observe"):
        policy.generate(2)
    policy.observe(_obs(ep, cfg, t), ep.action[:t], 2)
    with pytest.raises(ValueError, match="accepted phase"):
        policy.generate(None)
    chunk = policy.generate(3)
    assert isinstance(chunk, Chunk)
    assert chunk.actions.shape == (cfg.horizon, 7)
    assert np.all((chunk.actions[:, 6] >= 0) & (chunk.actions[:, 6] <= 1))
    # de-normalised: the arm channels are near the episode's attractor range, not near 0 +- 1
    assert np.all(np.abs(chunk.actions[:, :3] - ep.action[:, :3].mean(0)) < 1.0)
    if arch == "tract":
        assert chunk.gamma.shape == (cfg.horizon,) and np.all(np.diff(chunk.gamma) >= 0)
        assert chunk.pi.shape == (cfg.horizon + 1,) and chunk.pi.sum() == pytest.approx(1.0)
    else:
        assert chunk.gamma is None and chunk.pi is None
    assert policy.horizon == cfg.horizon and policy.uses_phase and policy.routed == (arch == "tract")


def test_from_checkpoint_gives_the_same_chunk(tmp_path, toy_data) -> None:
    data, cfg = toy_data
    model = _model(cfg, "tract")
    save_checkpoint(tmp_path, model, model.cfg, {})
    ep = _raw_episode(cfg, int(data.lengths[EPISODE]))
    chunks = []
    for policy in (TractPolicy(model, model.cfg, "cpu"), TractPolicy.from_checkpoint(tmp_path, "cpu")):
        policy.observe(_obs(ep, cfg, 10), ep.action[:10], 1)
        chunks.append(policy.generate(1))
    np.testing.assert_array_equal(chunks[0].actions, chunks[1].actions)
    np.testing.assert_array_equal(chunks[0].gamma, chunks[1].gamma)


def test_auto_device_picks_cuda_only_when_present() -> None:
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    assert resolve_device("cpu").type == "cpu"
