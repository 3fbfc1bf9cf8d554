"""Loss terms against their definitions, and the ordinary-TE term against the runtime ensemble."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tract_core import routing
from tract_core.ensemble import Lineage, TemporalEnsemble
from tract_core.policy import losses as L
from tract_core.policy.losses import StageSpec


def test_n0_preset_is_eq_9_and_baselines_drop_the_route_terms() -> None:
    assert StageSpec.preset("N0", "tract").weights == {
        "action": 10.0,
        "sb": 1.0,
        "route": 5.0,
        "grip": 10.0,
        "safe": 10.0,
        "alias": 1.0,
    }
    assert StageSpec.preset("N0", "flat").weights == {"action": 10.0, "grip": 10.0, "safe": 10.0}
    assert StageSpec.preset("N0", "act").weights == {"action": 1.0, "kl": 10.0}
    assert StageSpec.preset("N2", "tract").weights["sb"] == 0.2
    assert StageSpec.preset("N3", "tract").weights["sb_soft"] == 0.2
    assert "sb" not in StageSpec.preset("N3", "tract").weights
    assert set(StageSpec.preset("N2", "flat").weights) == {
        "action",
        "grip",
        "safe",
        "chunk7d",
        "overlap",
        "te",
    }


def test_history_refinement_adds_its_terms_to_the_n0_objective() -> None:
    n0 = StageSpec.preset("N0", "tract").weights
    for stage, boundary in (("N1", set()), ("N2", {"sb"}), ("N3", {"sb_soft"})):
        w = StageSpec.preset(stage, "tract").weights
        assert {k: v for k, v in n0.items() if k != "sb"}.items() <= w.items()
        assert set(w) - set(n0) - {"sb_soft"} == {"chunk7d", "overlap", "te"}
        assert {k for k in ("sb", "sb_soft") if k in w} == boundary


def test_the_manager_preset_supervises_the_ink_reader_or_the_rework_head() -> None:
    """A trunk model trains A_rw in the Manager stage; an ink model trains its reader there instead
    and fits A_rw after the stage (train.rework)."""
    for arch in ("act_phase", "flat", "tract"):
        assert StageSpec.preset("manager", arch).weights == {"phase": 1.0, "advance": 1.0, "rework": 1.0}
        ink = StageSpec.preset("manager", arch, rework_evidence="ink").weights
        assert ink == {"phase": 1.0, "advance": 1.0, "ink": 1.0}
    assert L.model_terms("tract", "ink") ^ L.model_terms("tract") == {"ink", "rework"}
    assert L.model_terms("act", "ink") == L.model_terms("act") == {"action", "kl"}


def test_stage_spec_rejects_what_the_curriculum_forbids() -> None:
    with pytest.raises(ValueError, match="no stage"):
        StageSpec.preset("N1", "act")
    with pytest.raises(ValueError, match="unknown"):
        StageSpec("N0", 1.0, {"acton": 1.0})
    with pytest.raises(ValueError, match="Manager terms"):
        StageSpec("N0", 1.0, {"action": 1.0, "phase": 1.0})
    with pytest.raises(ValueError, match="gate_mix"):
        StageSpec("N0", 1.5, {})


def test_masked_mean_normalises_by_each_samples_valid_horizon() -> None:
    x = torch.tensor([[1.0, 1.0, 9.0, 9.0], [2.0, 4.0, 6.0, 8.0], [5.0, 5.0, 5.0, 5.0]])
    valid = torch.tensor([[True, True, False, False], [True, True, True, True], [False] * 4])
    # (1/|V_t|) Σ_{j∈V_t} per sample, then over samples that have any valid query: (1 + 5) / 2
    assert float(L.masked_mean(x, valid)) == pytest.approx(3.0)


def test_route_bce_is_zero_for_the_oracle_gate_and_grows_with_a_late_boundary() -> None:
    H = 8
    k_star = torch.tensor([3, 8])
    oracle = routing.hard_gate(k_star, H)
    valid = torch.ones(2, H, dtype=torch.bool)
    assert float(L.route_bce(oracle, oracle, valid)) < 1e-4
    late = routing.hard_gate(torch.tensor([5, 8]), H)
    assert float(L.route_bce(late, oracle, valid)) > 1.0


def test_safety_hinge_measures_distance_outside_the_box() -> None:
    lo, hi = torch.tensor([0.0, 0.0, 0.0]), torch.tensor([1.0, 1.0, 1.0])
    pos = torch.tensor([[[0.5, 0.5, 0.5], [1.5, 0.5, -0.25]]])
    valid = torch.tensor([[True, True]])
    assert float(L.safety_hinge(pos, lo, hi, valid)) == pytest.approx((0.0 + 0.75) / 2)


def test_alias_margin_vanishes_only_when_the_labelled_path_wins_by_the_margin() -> None:
    target = torch.zeros(1, 4, 7)
    oracle = routing.hard_gate(torch.tensor([2]), 4)  # CURRENT for j < 2, NEXT after
    valid = torch.ones(1, 4, dtype=torch.bool)
    good_cur = torch.cat([torch.zeros(1, 2, 7), torch.ones(1, 2, 7)], 1)
    good_nxt = 1.0 - good_cur
    assert float(L.alias_margin(good_cur, good_nxt, target, oracle, valid, 0.1)) == 0.0
    # aliased paths (identical actions) pay exactly the margin
    assert float(L.alias_margin(good_cur, good_cur, target, oracle, valid, 0.1)) == pytest.approx(0.1)
    # swapped semantics pay the margin plus the error gap
    assert float(L.alias_margin(good_nxt, good_cur, target, oracle, valid, 0.1)) == pytest.approx(1.1)


def test_overlap_vanishes_for_chunks_that_agree_on_shared_instants() -> None:
    B, T, H = 1, 4, 5
    traj = torch.randn(B, T + H, 7)
    chunks = torch.stack([traj[:, t : t + H] for t in range(T)], dim=1)
    phase = torch.zeros(B, T, dtype=torch.long)
    pad = torch.zeros(B, T, H, dtype=torch.bool)
    assert float(L.overlap_l1(chunks, phase, pad)) < 1e-7
    noisy = chunks + 0.1 * torch.randn_like(chunks)
    assert float(L.overlap_l1(noisy, phase, pad)) > 0.01
    # a phase change between two ticks cuts the lineage: that pair is not compared
    cut = noisy.clone()
    cut[:, 2:] += 5.0
    phase_cut = torch.tensor([[0, 0, 1, 1]])
    assert float(L.overlap_l1(cut, phase_cut, pad)) < 1.0


def test_te_fusion_equals_the_runtime_temporal_ensemble() -> None:
    rng = np.random.default_rng(0)
    T, H = 7, 4
    chunks = rng.normal(size=(T, H, 7))
    phase = np.array([0, 0, 0, 1, 1, 1, 1])
    fused, has = L.te_fuse(
        torch.tensor(chunks)[None], torch.tensor(phase)[None], torch.zeros(1, T, H, dtype=torch.bool), 0.01
    )
    te = TemporalEnsemble(H)
    for t in range(T):
        if t and phase[t] != phase[t - 1]:
            te.clear()  # the runtime clears lineage on an accepted transition
        lineage = Lineage(episode=0, phase=int(phase[t]), transition_seq=int(phase[t]), epoch=0)
        te.add(chunks[t], t, lineage)
        expected = te.fuse(t, lineage)
        assert bool(has[0, t])
        np.testing.assert_allclose(fused[0, t].numpy(), expected.action, rtol=1e-10, atol=1e-12)
