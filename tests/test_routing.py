import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from tract_core import routing
from tract_core.task_graph import WIPING_GRAPH, Phase

G = WIPING_GRAPH
H = 8


def distributions(horizon: int):
    return st.lists(st.floats(0.0, 1.0), min_size=horizon + 1, max_size=horizon + 1).filter(
        lambda w: sum(w) > 1e-6
    )


@settings(max_examples=300, deadline=None)
@given(st.lists(distributions(H), min_size=1, max_size=4))
def test_gate_is_the_cdf_of_pi_and_monotone(rows):
    w = np.array(rows, dtype=np.float64)
    pi = w / w.sum(axis=1, keepdims=True)
    gamma = routing.boundary_gate(torch.tensor(pi)).numpy()
    assert gamma.shape == (len(rows), H)
    for b in range(len(rows)):
        for j in range(H):
            assert gamma[b, j] == pytest.approx(sum(pi[b, : j + 1]), abs=1e-12)
    assert np.all(np.diff(gamma, axis=1) >= 0.0)
    assert np.all((gamma >= 0.0) & (gamma <= 1.0))
    # The mass left after the last query is π(H), "no transition inside the chunk".
    assert np.allclose(1.0 - gamma[:, -1], pi[:, -1], atol=1e-12)


def test_one_hot_pi_gives_the_oracle_gate():
    for k in range(H + 1):
        pi = torch.zeros(H + 1, dtype=torch.float64)
        pi[k] = 1.0
        expected = torch.tensor([1.0 if j >= k else 0.0 for j in range(H)], dtype=torch.float64)
        assert torch.equal(routing.boundary_gate(pi), expected)
        assert torch.equal(routing.hard_gate(torch.tensor(k), H).double(), expected)
        assert routing.boundary_argmax(pi).item() == k


def k_star(labels: list[int], current: int, valid: list[bool] | None = None) -> int:
    valid = [True] * len(labels) if valid is None else valid
    return int(
        routing.hard_boundary_target(
            torch.tensor(labels), torch.tensor(current), torch.tensor(valid), G
        ).item()
    )


P0, P1, P2, P3, P4, P5 = (int(p) for p in Phase)


def test_hard_target_endpoints_and_crossing():
    assert k_star([P3] * H, P2) == 0  # the whole chunk is NEXT
    assert k_star([P2] * H, P2) == H  # no transition inside the chunk
    assert k_star([P2] * 3 + [P3] * (H - 3), P2) == 3
    assert k_star([P0] * (H - 1) + [P1], P0) == H - 1


def test_terminal_phase_fixes_h():
    assert k_star([P5] * H, P5) == H
    assert k_star([P5, P5, P0, P0, P0, P0, P0, P0], P5) == H


def test_rework_is_excluded_from_the_boundary():
    # P4 -> P2 is a rework edge, not n(P4) = P5: it never sets k*.
    assert k_star([P4, P4, P2, P2, P2, P2, P2, P2], P4) == H
    # The rework event ends the route support, so a later n(c) behind it does not count either.
    assert k_star([P4, P2, P3, P4, P5, P5, P5, P5], P4) == H
    # Advancing first is an ordinary boundary.
    assert k_star([P4, P4, P4, P5, P5, P5, P5, P5], P4) == 3


def test_validity_mask():
    labels = [P2, P3, P3, P3, P3, P3, P3, P3]
    valid = [True, False, True, True, True, True, True, True]
    assert k_star(labels, P2, valid) == 2  # the first *valid* NEXT query
    assert k_star([P3] * H, P2, [False] * H) == H
    # A padded query's label is not evidence: it neither sets k* nor ends the support.
    assert k_star([P2, P0, P3, P3, P3, P3, P3, P3], P2, [True, False] + [True] * 6) == 2


def test_hard_target_is_batched():
    cases = [
        ([P3] * H, P2),
        ([P2] * H, P2),
        ([P2] * 5 + [P3] * 3, P2),
        ([P5] * H, P5),
        ([P4, P4, P2, P2, P2, P2, P2, P2], P4),
    ]
    labels = torch.tensor([c[0] for c in cases])
    current = torch.tensor([c[1] for c in cases])
    valid = torch.ones_like(labels, dtype=torch.bool)
    batched = routing.hard_boundary_target(labels, current, valid, G)
    assert batched.tolist() == [k_star(lab, c) for lab, c in cases] == [0, H, 5, H, H]


@settings(max_examples=200, deadline=None)
@given(st.sampled_from([P0, P1, P2, P3, P4]), st.integers(0, H))
def test_route_labels_reproduce_a_two_segment_expert_chunk(current, a):
    n = G.successor(current)
    labels = [current] * a + [n] * (H - a)
    k = k_star(labels, current)
    assert k == a
    route = routing.route_labels(torch.tensor(k), torch.tensor(current), G, H)
    assert route.tolist() == labels


def test_route_labels_hand_example():
    route = routing.route_labels(torch.tensor([2, 0, H]), torch.tensor([P2, P3, P5]), G, H)
    assert route.tolist() == [[P2, P2] + [P3] * 6, [P4] * H, [P5] * H]


def test_route_support_stops_at_rework_and_oscillation():
    labels = torch.tensor([[P4, P4, P2, P3, P4, P5, P5, P5], [P2, P3, P2, P3, P3, P3, P3, P3]])
    current = torch.tensor([P4, P2])
    valid = torch.ones_like(labels, dtype=torch.bool)
    support = routing.route_support(labels, current, valid, G)
    assert support.tolist() == [[True, True] + [False] * 6, [True, True] + [False] * 6]


def test_boundary_targets_hard_and_soft():
    k = torch.tensor([0, 3, H, H])
    c = torch.tensor([P2, P2, P2, P5])
    hard = routing.boundary_target(k, c, G, H)
    assert torch.equal(hard, torch.nn.functional.one_hot(k, H + 1).to(hard.dtype))
    soft = routing.boundary_target(k, c, G, H, width=1.0)
    assert torch.allclose(soft.sum(-1), torch.ones(4))
    assert soft.argmax(-1).tolist() == [0, 3, H, H]
    # Interior target: the discretised Gaussian, e.g. y(k*±1) / y(k*) = exp(-1/2).
    assert soft[1, 2] / soft[1, 3] == pytest.approx(np.exp(-0.5), rel=1e-6)
    assert soft[1, 4] / soft[1, 3] == pytest.approx(np.exp(-0.5), rel=1e-6)
    assert soft[2, H - 1] > 0.0
    # The terminal phase keeps its one-hot target at H.
    assert torch.equal(soft[3], hard[3])


def test_routed_query_matches_hand_computation():
    # banks[p, j, d] = 10 p + j + 0.5 d: a recognisable value per phase, query and channel.
    P, D = G.num_phases, 2
    banks = torch.tensor(
        [[[10.0 * p + j + 0.5 * d for d in range(D)] for j in range(H)] for p in range(P)],
        dtype=torch.float64,
    )
    gamma = torch.linspace(0.0, 1.0, H, dtype=torch.float64)
    out = routing.routed_query(banks, gamma.expand(2, H), torch.tensor([P2, P5]), G)
    for j in range(H):
        g = gamma[j].item()
        for d in range(D):
            expected = (1 - g) * (20.0 + j + 0.5 * d) + g * (30.0 + j + 0.5 * d)
            assert out[0, j, d].item() == pytest.approx(expected)
            # The terminal phase P5 routes to itself, so the gate changes nothing.
            assert out[1, j, d].item() == pytest.approx(50.0 + j + 0.5 * d)


def test_routed_action_matches_hand_computation():
    P, A = G.num_phases, 3
    shared = torch.full((1, H, A), 0.25, dtype=torch.float64)
    residuals = torch.arange(P, dtype=torch.float64).reshape(1, P, 1, 1).expand(1, P, H, A) * 1.0
    gamma = torch.tensor([[0.0, 0.0, 0.3, 0.6, 1.0, 1.0, 1.0, 1.0]], dtype=torch.float64)
    out = routing.routed_action(shared, residuals, gamma, torch.tensor([P3]), G)
    # residual of phase p is p: a = 0.25 + (1 - γ) * 3 + γ * 4 = 3.25 + γ.
    expected = (0.25 + 3.0 + gamma).unsqueeze(-1).expand(1, H, A)
    assert torch.allclose(out, expected)
    # The per-phase paths really are selected: a different current phase changes the answer.
    out2 = routing.routed_action(shared, residuals, gamma, torch.tensor([P0]), G)
    assert torch.allclose(out2, (0.25 + 0.0 + gamma).unsqueeze(-1).expand(1, H, A))


def test_padding_labels_never_match_a_terminal_phase():
    # Padding is labelled -1, like the missing successor of a terminal phase; even if it is marked
    # valid it must not count as a boundary.
    assert k_star([P5, -1, -1, -1, -1, -1, -1, -1], P5) == H
