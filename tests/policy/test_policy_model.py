"""The generators' structure: monotone γ, Eqs. 7-8 by hand, the oracle curriculum, parameter sets."""

from __future__ import annotations

import pytest
import torch
from policy_helpers import batch_of, tiny_config

from tract_core import routing
from tract_core.policy.config import ARCHS, PolicyConfig
from tract_core.policy.losses import StageSpec
from tract_core.policy.model import TractModel, build_model


def _random_memory(model: TractModel, n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    cfg = model.cfg
    s = cfg.image_size
    images = torch.randint(0, 256, (n, len(cfg.cameras), 3, s, s), generator=g, dtype=torch.uint8)
    state = torch.randn(n, 13, generator=g) * 3
    hist = torch.randn(n, cfg.exec_len, 7, generator=g) * 3
    mask = torch.rand(n, cfg.exec_len, generator=g) > 0.3
    return model.encode(images, state, hist, mask)


def _scramble(model: TractModel, seed: int) -> None:
    """Large random weights, so that π is far from uniform and the gate has structure."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn(p.shape, generator=g) * 0.5)


@pytest.mark.parametrize("seed", range(4))
def test_gamma_is_monotone_cdf_of_pi_on_random_inputs(seed: int) -> None:
    torch.manual_seed(seed)
    model = build_model(tiny_config("tract")).eval()
    _scramble(model, seed)
    memory = _random_memory(model, 24, seed)
    phase = torch.arange(24) % model.cfg.num_phases
    with torch.no_grad():
        out = model.decode(memory, phase)
    gamma, pi = out.gamma, torch.softmax(out.pi_logits, -1)
    assert gamma.shape == (24, model.cfg.horizon)
    assert torch.all(gamma[:, 1:] >= gamma[:, :-1])
    assert torch.all((gamma >= 0) & (gamma <= 1))
    torch.testing.assert_close(gamma, torch.cumsum(pi, -1)[:, :-1], atol=1e-6, rtol=0)
    assert float(pi.std(-1).mean()) > 1e-3  # the scramble gave π real structure


def test_routed_query_and_action_follow_eqs_7_and_8_by_hand() -> None:
    torch.manual_seed(0)
    model = build_model(tiny_config("tract")).eval()
    _scramble(model, 1)
    gen, graph = model.generator, model.cfg.graph
    memory = _random_memory(model, 6, 3)
    phase = torch.tensor([0, 1, 2, 3, 4, 5])
    with torch.no_grad():
        out = model.decode(memory, phase)
        for i, c in enumerate(phase.tolist()):
            n = graph.successor_or_self(c)
            g = out.gamma[i][:, None]
            q = (1 - g) * gen.queries[c] + g * gen.queries[n]
            z = gen.decoder(q[None], memory[i : i + 1], gen.phase_emb(phase[i : i + 1]))[0]
            torch.testing.assert_close(z, out.z[i], atol=1e-5, rtol=1e-5)
            shared = gen.shared(z)
            r_c = z @ gen.residuals.weight[c] + gen.residuals.bias[c]
            r_n = z @ gen.residuals.weight[n] + gen.residuals.bias[n]
            torch.testing.assert_close(out.raw[i], shared + (1 - g) * r_c + g * r_n, atol=1e-5, rtol=1e-5)
    # the gripper (channel 6) rides on the same route: it differs between CURRENT and NEXT paths
    assert float((out.residuals[:, 0, :, 6] - out.residuals[:, 1, :, 6]).abs().max()) > 1e-3


def test_gate_mix_runs_the_oracle_to_predicted_curriculum() -> None:
    torch.manual_seed(0)
    model = build_model(tiny_config("tract")).eval()
    memory = _random_memory(model, 5, 0)
    phase = torch.tensor([0, 1, 2, 3, 5])
    k_star = torch.tensor([0, 3, 7, 10, 10])
    oracle = routing.hard_gate(k_star, model.cfg.horizon)
    with torch.no_grad():
        at0 = model.decode(memory, phase, oracle, gate_mix=0.0)
        at1 = model.decode(memory, phase, oracle, gate_mix=1.0)
        half = model.decode(memory, phase, oracle, gate_mix=0.5)
    torch.testing.assert_close(at0.gamma, oracle)
    torch.testing.assert_close(at1.gamma, at1.gamma_pred)
    torch.testing.assert_close(half.gamma, 0.5 * oracle + 0.5 * at1.gamma_pred)
    assert not torch.allclose(at0.raw, at1.raw)


@pytest.mark.parametrize("arch", ARCHS)
def test_nominal_and_manager_parameters_are_disjoint_and_cover_the_model(arch: str) -> None:
    model = build_model(tiny_config(arch))
    nominal = {id(p) for p in model.nominal_parameters()}
    manager = {id(p) for p in model.manager_parameters()}
    assert not nominal & manager
    assert nominal | manager == {id(p) for p in model.parameters()}
    assert bool(manager) == (arch != "act")


@pytest.mark.parametrize("arch", ["act_phase", "tract"])
def test_each_stage_only_reaches_its_own_parameter_set(arch: str, toy_data) -> None:
    data, cfg = toy_data
    model = build_model(PolicyConfig.from_dict({**cfg.to_dict(), "arch": arch}))
    batch = batch_of(data, 4, 2)
    manager = {id(p) for p in model.manager_parameters()}
    for stage, own in (("N0", False), ("manager", True)):
        model.zero_grad(set_to_none=True)
        model.compute_losses(batch, StageSpec.preset(stage, arch))["total"].backward()
        for p in model.parameters():
            if (id(p) in manager) != own:
                assert p.grad is None or not p.grad.any(), f"{stage} reached a parameter of the other set"
        assert any(
            p.grad is not None and p.grad.any() for p in model.parameters() if (id(p) in manager) == own
        )


def test_flat_and_routed_generators_have_equal_capacity() -> None:
    for overrides in ({}, {"d_model": 64, "head_hidden": 64}):
        counts = {
            a: sum(p.numel() for p in build_model(PolicyConfig(arch=a, **overrides)).parameters())
            for a in ARCHS
        }
        assert abs(counts["flat"] - counts["tract"]) / counts["tract"] < 0.002, counts


def test_a_routed_model_needs_an_accepted_phase() -> None:
    model = build_model(tiny_config("tract"))
    with pytest.raises(ValueError, match="accepted phase"):
        model.decode(_random_memory(model, 1, 0), None)
