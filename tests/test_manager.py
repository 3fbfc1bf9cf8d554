import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tract_core.manager import PhaseManager, PhaseManagerConfig
from tract_core.task_graph import WIPING_GRAPH, Phase

G = WIPING_GRAPH
P0, P1, P2, P3, P4, P5 = (int(p) for p in Phase)

SEQUENCES_PER_EXAMPLE = 60
EXAMPLES = 200  # 12,000 random evidence sequences in all


def reference_phases(cfg: PhaseManagerConfig, ticks: list[tuple[int, float, float, bool]]) -> list[int]:
    """An independent, history-based statement of the acceptance rule.

    Since the last transition it keeps one entry per tick: the tick's evidence for each edge on a
    valid tick, a break on an invalid tick when invalid ticks reset the debounce, nothing otherwise.
    An edge is ready when the last ``debounce`` entries all carry its evidence.
    """
    c, history, out = G.initial, [], []
    for raw, p_adv, e_rw, valid in ticks:
        if not valid:
            if cfg.invalid_resets_debounce:
                history.append(None)
            out.append(c)
            continue
        n = G.successor(c)
        r = G.rework[c][0] if G.rework[c] else None
        adv = n is not None and p_adv >= cfg.advance_threshold and (not cfg.require_raw_agreement or raw == n)
        rw = r is not None and e_rw >= cfg.rework_threshold and (not cfg.require_raw_agreement or raw == r)
        history.append((adv, rw))
        a_ready = ready(history, 0, cfg.advance_debounce)
        r_ready = ready(history, 1, cfg.rework_debounce)
        if a_ready != r_ready:
            c = n if a_ready else r
            history = []
        out.append(c)
    return out


def ready(history: list, edge: int, debounce: int) -> bool:
    tail = history[-debounce:]
    return len(tail) == debounce and all(e is not None and e[edge] for e in tail)


def random_sequence(rng: np.random.Generator) -> list[tuple[int, float, float, bool]]:
    """Bursty evidence: each stream switches between a low and a high regime, so debounced runs occur."""
    length = int(rng.integers(1, 50))
    adv_high, rw_high = bool(rng.random() < 0.5), bool(rng.random() < 0.3)
    ticks = []
    for _ in range(length):
        if rng.random() < 0.2:
            adv_high = not adv_high
        if rng.random() < 0.15:
            rw_high = not rw_high
        p_adv = rng.uniform(0.4, 1.0) if adv_high else rng.uniform(0.0, 0.6)
        e_rw = rng.uniform(0.4, 1.0) if rw_high else rng.uniform(0.0, 0.6)
        ticks.append((int(rng.integers(0, G.num_phases)), p_adv, e_rw, bool(rng.random() < 0.85)))
    return ticks


configs = st.builds(
    PhaseManagerConfig,
    advance_threshold=st.sampled_from([0.5, 0.7, 0.9]),
    advance_debounce=st.integers(1, 4),
    rework_threshold=st.sampled_from([0.5, 0.8]),
    rework_debounce=st.integers(1, 4),
    require_raw_agreement=st.booleans(),
    invalid_resets_debounce=st.booleans(),
)

totals = {"sequences": 0, "transitions": 0, "reworks": 0}


@settings(max_examples=EXAMPLES, deadline=None, derandomize=True)
@given(configs, st.integers(0, 2**32 - 1))
def test_manager_never_leaves_the_graph_and_matches_the_rule(cfg, seed):
    rng = np.random.default_rng(seed)
    manager = PhaseManager(G, cfg)
    for _ in range(SEQUENCES_PER_EXAMPLE):
        ticks = random_sequence(rng)
        manager.reset()
        phases = [G.initial]
        for raw, p_adv, e_rw, valid in ticks:
            prev, q_prev = manager.phase, manager.transition_seq
            d = manager.step(raw, p_adv, e_rw, valid)
            assert d.previous == prev and d.phase == manager.phase
            assert d.phase in G.legal(prev) and d.legal
            assert d.transition == (d.phase != prev)
            assert d.transition_seq == manager.transition_seq == q_prev + int(d.transition)
            assert d.rework == (d.transition and G.is_rework(prev, d.phase))
            assert valid or not d.transition
            phases.append(d.phase)
            totals["transitions"] += int(d.transition)
            totals["reworks"] += int(d.rework)
        assert G.is_legal_sequence(phases)
        assert phases[1:] == reference_phases(cfg, ticks)
        totals["sequences"] += 1


def test_the_property_run_covered_enough_sequences_and_events():
    # Guards against a vacuous property run; runs it here if it was deselected.
    if totals["sequences"] == 0:
        test_manager_never_leaves_the_graph_and_matches_the_rule()
    assert totals["sequences"] >= 10_000
    assert totals["transitions"] > 5_000 and totals["reworks"] > 100


def run(manager: PhaseManager, ticks: list[tuple[int, float, float, bool]]):
    return [manager.step(*t) for t in ticks]


def test_advance_needs_debounce_consecutive_valid_ticks():
    m = PhaseManager(G, PhaseManagerConfig(advance_debounce=3))
    out = run(m, [(P1, 0.9, 0.0, True)] * 2 + [(P1, 0.1, 0.0, True)] + [(P1, 0.9, 0.0, True)] * 2)
    assert not any(d.transition for d in out)  # the low tick broke the run
    d = m.step(P1, 0.9, 0.0, True)
    assert d.transition and d.phase == P1 and d.event == "advance" and d.transition_seq == 1
    # The counter restarts in the new phase.
    assert not m.step(P2, 0.9, 0.0, True).transition


def test_invalid_ticks_carry_no_evidence():
    high_valid, high_invalid = (P0, 1.0, 0.0, True), (P0, 1.0, 0.0, False)
    # Default: an invalid tick freezes the count (1, frozen, 2, 3 -> accept on the 4th tick).
    m = PhaseManager(G, PhaseManagerConfig(advance_debounce=3))
    out = run(m, [high_valid, high_invalid, high_valid, high_valid])
    assert [d.transition for d in out] == [False, False, False, True]
    assert out[1].event == "invalid_tick" and out[1].advance_count == 1
    # Reset variant: the invalid tick restarts the count.
    m = PhaseManager(G, PhaseManagerConfig(advance_debounce=3, invalid_resets_debounce=True))
    out = run(m, [high_valid, high_invalid, high_valid, high_valid, high_valid])
    assert [d.transition for d in out] == [False, False, False, False, True]
    # Even with a debounce of one, an invalid tick never transitions.
    m = PhaseManager(G, PhaseManagerConfig(advance_debounce=1))
    assert not any(d.transition for d in run(m, [high_invalid] * 10))
    assert m.phase == P0


def test_p4_to_p2_only_through_the_rework_edge():
    cfg = PhaseManagerConfig(advance_debounce=2, rework_debounce=2)
    m = PhaseManager(G, cfg)
    m.reset(initial=P4)
    # Advance evidence in P4 goes to n(P4) = P5, never to P2, whatever the raw proposal says.
    out = run(m, [(P2, 0.9, 0.0, True)] * 2)
    assert out[-1].phase == P5 and not out[-1].rework
    m.reset(initial=P4)
    out = run(m, [(P2, 0.0, 0.9, True)] * 2)
    assert out[-1].phase == P2 and out[-1].rework and out[-1].event == "rework"
    assert out[-1].transition_seq == 1 and out[-1].transition
    # A raw P2 proposal alone does nothing: c̃ is diagnostic.
    m.reset(initial=P4)
    assert all(d.phase == P4 for d in run(m, [(P2, 0.0, 0.0, True)] * 20))
    # Rework evidence in a phase without a rework edge is ignored.
    m.reset(initial=P3)
    assert all(d.phase == P3 for d in run(m, [(P2, 0.0, 1.0, True)] * 20))


def test_conflicting_edges_hold_until_one_evidence_remains():
    m = PhaseManager(G, PhaseManagerConfig(advance_debounce=2, rework_debounce=2))
    m.reset(initial=P4)
    out = run(m, [(P4, 0.9, 0.9, True)] * 3)
    assert [d.event for d in out] == [None, "conflict", "conflict"] and m.phase == P4
    d = m.step(P4, 0.9, 0.1, True)
    assert d.phase == P5 and d.event == "advance"


def test_raw_agreement_option():
    m = PhaseManager(G, PhaseManagerConfig(advance_debounce=2, require_raw_agreement=True))
    assert not any(d.transition for d in run(m, [(P0, 1.0, 0.0, True)] * 5))
    out = run(m, [(P1, 1.0, 0.0, True)] * 2)
    assert out[-1].transition and m.phase == P1


def test_terminal_phase_holds():
    m = PhaseManager(G, PhaseManagerConfig(advance_debounce=1))
    m.reset(initial=P5)
    assert all(d.phase == P5 and not d.transition for d in run(m, [(P0, 1.0, 1.0, True)] * 10))


def test_full_task_sequence_bumps_q_per_transition():
    m = PhaseManager(G, PhaseManagerConfig(advance_debounce=1, rework_debounce=1))
    evidence = [(0.9, 0.0)] * 4 + [(0.0, 0.9)] + [(0.9, 0.0)] * 3
    out = [m.step(P0, p, e, True) for p, e in evidence]
    assert [d.phase for d in out] == [P1, P2, P3, P4, P2, P3, P4, P5]
    assert [d.transition_seq for d in out] == list(range(1, 9))
    assert [d.rework for d in out] == [False] * 4 + [True] + [False] * 3


def test_raw_mode_follows_the_raw_proposal():
    m = PhaseManager(G, PhaseManagerConfig(mode="raw"))
    raw = [P0, P3, P3, P1, P5, P5, P2, P0]
    valid = [True, True, False, True, False, True, True, True]
    out = [m.step(r, None, None, v) for r, v in zip(raw, valid, strict=True)]
    assert [d.phase for d in out] == raw
    assert [d.transition for d in out] == [False, True, False, True, True, False, True, True]
    assert [d.transition_seq for d in out] == [0, 1, 1, 2, 3, 3, 4, 5]
    # It has no authority: illegal jumps are emitted and flagged.
    assert [d.legal for d in out] == [True, False, True, False, False, True, False, False]


def test_config_round_trips_through_json_and_rejects_unknown_keys():
    cfg = PhaseManagerConfig(
        mode="raw", advance_threshold=0.7, advance_debounce=5, require_raw_agreement=True
    )
    assert PhaseManagerConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    with pytest.raises(ValueError):
        PhaseManagerConfig.from_dict({"debounce": 3})
    with pytest.raises(ValueError):
        PhaseManagerConfig(advance_debounce=0)


def test_bad_inputs_fail_loudly():
    m = PhaseManager(G)
    with pytest.raises(ValueError):
        m.step(P0, None, 0.0, True)
    with pytest.raises(ValueError):
        m.step(G.num_phases, 0.0, 0.0, True)


def test_reset_restores_the_initial_phase():
    m = PhaseManager(G, PhaseManagerConfig(advance_debounce=1))
    run(m, [(P0, 1.0, 0.0, True)] * 3)
    assert m.phase == P3 and m.transition_seq == 3
    m.reset()
    assert m.phase == G.initial and m.transition_seq == 0
