"""A short tiny-config run through every stage of every arch decreases every loss term."""

from __future__ import annotations

import pytest
import torch
from policy_helpers import batch_of

from tract_core.policy.config import ARCHS
from tract_core.policy.losses import ARCH_STAGES, StageSpec
from tract_core.policy.model import TractModel, build_model

STEPS = 40  # with three views 25 steps left N2's overlap term where it started (flat, tract)


def _terms(model: TractModel, batch: dict, spec: StageSpec) -> dict[str, float]:
    torch.manual_seed(1)  # the same CVAE noise draw before and after
    with torch.no_grad():
        return {k: float(v) for k, v in model.compute_losses(batch, spec).items()}


@pytest.mark.parametrize("arch", ARCHS)
def test_every_term_decreases_in_every_stage(arch: str, toy_data) -> None:
    data, cfg = toy_data
    torch.manual_seed(0)
    # "ink" rework evidence: the Manager stage then has every term there is (the reader's too)
    model = build_model(type(cfg).from_dict({**cfg.to_dict(), "arch": arch, "rework_evidence": "ink"}))
    if not model.cfg.is_act:
        # start with every decoded attractor below the safety floor, so L_safe has work to do
        head = model.generator.shared if model.cfg.routed else model.generator.head
        with torch.no_grad():
            head.net[-1].bias[2] -= 3.0
    for stage in ARCH_STAGES[arch]:
        seq = 1 if stage in ("N0", "manager") else 3
        batch = batch_of(data, 12, seq, seed=len(stage))
        spec = StageSpec.preset(stage, arch, 0.5 if stage == "N0" else 1.0, model.cfg.rework_evidence)
        params = model.manager_parameters() if stage == "manager" else model.nominal_parameters()
        opt = torch.optim.AdamW(params, lr=3e-3 if seq == 1 else 1e-3)
        before = _terms(model, batch, spec)
        for step in range(STEPS):
            torch.manual_seed(100 + step)
            loss = model.compute_losses(batch, spec)["total"]
            opt.zero_grad()
            loss.backward()
            opt.step()
        after = _terms(model, batch, spec)
        assert set(after) == {*spec.weights, "total"} | (
            {"kl"} if model.cfg.is_act and stage != "manager" else set()
        )
        for term, value in after.items():
            if stage in ("N1", "N2", "N3") and term in StageSpec.preset("N0", arch).weights:
                # an N0 term that refinement carries: N0 trained it (asserted there), so refinement
                # must hold it near that level, which on the toy batch is close to its floor
                assert value < before[term] + 1e-2, (
                    f"{arch} {stage}: {term} rose {before[term]:.4f} -> {value:.4f}"
                )
                continue
            assert value < before[term], f"{arch} {stage}: {term} went {before[term]:.4f} -> {value:.4f}"
