"""Monotone CURRENT-to-NEXT routing of a chunk's future queries, as batched torch functions.

Equation numbers follow the compiled paper (one number per ``equation`` environment): Eq. (2) the
route labels, Eq. (6) the boundary distribution and its cumulative gate, Eq. (7) the routed query,
Eq. (8) the routed action. Shapes use ``...`` for any leading batch dimensions, H for the horizon,
P for the number of phases. Phases and boundaries are integer (long) tensors.

A terminal phase has no successor; routing maps it to itself (its NEXT bank is its own bank), and
its hard boundary target is always H.
"""

from __future__ import annotations

import torch
from torch import Tensor

from tract_core.task_graph import TaskGraph


def next_phase(current: Tensor, graph: TaskGraph) -> Tensor:
    """n(c) for each element of ``current``, a terminal phase mapped to itself."""
    table = torch.tensor([graph.successor_or_self(c) for c in range(graph.num_phases)], device=current.device)
    return table[current]


def _successor_or_minus_one(current: Tensor, graph: TaskGraph) -> Tensor:
    """n(c), or -1 for a terminal phase (-1 also marks padding labels, so callers mask it)."""
    table = [-1 if graph.is_terminal(c) else graph.successor(c) for c in range(graph.num_phases)]
    return torch.tensor(table, device=current.device)[current]


def boundary_gate(pi: Tensor) -> Tensor:
    """γ_{t,j} = P(k_t ≤ j) = Σ_{r≤j} π_t(r) for j = 0..H-1 (Eq. 6).

    ``pi`` is a distribution over k ∈ {0..H}, shape [..., H+1]; the result has shape [..., H]. The
    cumulative sum of a non-negative π is non-decreasing, so the gate is monotone by construction;
    the clamp only trims floating-point overshoot above 1 and keeps that order.
    """
    return torch.cumsum(pi, dim=-1)[..., :-1].clamp(0.0, 1.0)


def boundary_argmax(pi: Tensor) -> Tensor:
    """k_t = argmax_k π_t(k) ∈ {0..H}, the boundary the telemetry reports."""
    return pi.argmax(dim=-1)


def hard_gate(k: Tensor, horizon: int) -> Tensor:
    """The oracle gate 1[j ≥ k] for j = 0..H-1: γ of a one-hot π at k, used with ground-truth routes."""
    j = torch.arange(horizon, device=k.device)
    return (j >= k.unsqueeze(-1)).to(torch.get_default_dtype())


def route_labels(k: Tensor, current: Tensor, graph: TaskGraph, horizon: int) -> Tensor:
    """c^route_{t+j} = c_t for j < k_t, else n(c_t) (Eq. 2); shape [..., H]."""
    j = torch.arange(horizon, device=k.device)
    return torch.where(j < k.unsqueeze(-1), current.unsqueeze(-1), next_phase(current, graph).unsqueeze(-1))


def route_support(labels: Tensor, current: Tensor, valid: Tensor, graph: TaskGraph) -> Tensor:
    """Queries an expert chunk's labels can be represented by the route family of Eq. (2).

    The family is a CURRENT prefix followed by a legal-NEXT suffix. Scanning the valid queries in
    order, support ends at the first label that is neither c nor n(c), or that returns to c after
    n(c) was seen (a rework target such as P4→P2, an unrelated phase, an oscillation). Everything from
    there on belongs to a lineage the runtime would have cleared. Invalid queries never end support;
    the result is ``valid`` and-ed with the supported prefix, shape [..., H].
    """
    successor = _successor_or_minus_one(current, graph).unsqueeze(-1)
    is_next = valid & (labels == successor) & (successor >= 0)
    seen_next = torch.cummax(is_next.int(), dim=-1).values.bool()
    is_cur = valid & (labels == current.unsqueeze(-1)) & ~seen_next
    leaves = valid & ~is_next & ~is_cur
    return valid & (torch.cumsum(leaves.int(), dim=-1) == 0)


def hard_boundary_target(labels: Tensor, current: Tensor, valid: Tensor, graph: TaskGraph) -> Tensor:
    """k*_t: the first supported valid query whose label is n(c_t), else H (Sec. III-C).

    ``labels`` are the expert's per-query phase labels [..., H], ``current`` the accepted phase c_t
    [...], ``valid`` the horizon mask [..., H] (False past the episode end). A terminal phase has no
    n(c) and gets H. Rework targets are not n(c), so they never count, and they end the route support
    (:func:`route_support`), so a later n(c) label behind a rework event does not count either.
    """
    horizon = labels.shape[-1]
    successor = _successor_or_minus_one(current, graph)
    hit = route_support(labels, current, valid, graph) & (labels == successor.unsqueeze(-1))
    first = hit.int().argmax(dim=-1)
    return torch.where(hit.any(dim=-1), first, torch.full_like(first, horizon))


def boundary_target(
    k_star: Tensor, current: Tensor, graph: TaskGraph, horizon: int, width: float = 0.0
) -> Tensor:
    """Boundary target y_t(k) over k ∈ {0..H} for the structured-boundary loss of Eq. (9).

    ``width == 0`` gives the one-hot hard target (N0-N2). ``width > 0`` gives the soft target used
    for N3: a discretised Gaussian exp(-(k - k*)² / 2 width²) renormalised over {0..H}, i.e. the
    annotated boundary is trusted to about ±width queries. A terminal phase keeps the one-hot target
    at H, since it has no boundary to be uncertain about.
    """
    k = torch.arange(horizon + 1, device=k_star.device, dtype=torch.get_default_dtype())
    one_hot = (k == k_star.unsqueeze(-1)).to(k.dtype)
    if width == 0.0:
        return one_hot
    if width < 0.0:
        raise ValueError("width must be non-negative")
    soft = torch.exp(-((k - k_star.unsqueeze(-1)) ** 2) / (2.0 * width**2))
    soft = soft / soft.sum(dim=-1, keepdim=True)
    terminal = torch.tensor([graph.is_terminal(c) for c in range(graph.num_phases)], device=k_star.device)
    return torch.where(terminal[current].unsqueeze(-1), one_hot, soft)


def routed_query(banks: Tensor, gamma: Tensor, current: Tensor, graph: TaskGraph) -> Tensor:
    """Q̃_{t,j} = (1 - γ_{t,j}) Q_j^(c_t) + γ_{t,j} Q_j^(n(c_t)) (Eq. 7).

    ``banks`` are the phase-specific query banks [P, H, D]; the result has shape [..., H, D].
    """
    q_cur = banks[current]
    q_next = banks[next_phase(current, graph)]
    g = gamma.unsqueeze(-1)
    return (1.0 - g) * q_cur + g * q_next


def routed_action(
    shared: Tensor, residuals: Tensor, gamma: Tensor, current: Tensor, graph: TaskGraph
) -> Tensor:
    """a_{t,j} = H_shared(z_{t,j}) + (1 - γ_{t,j}) R_c(z_{t,j}) + γ_{t,j} R_n(c)(z_{t,j}) (Eq. 8).

    ``shared`` is H_shared's output [..., H, A]; ``residuals`` stacks every phase's residual output
    [..., P, H, A]; ``gamma`` is [..., H]. Returns [..., H, A].
    """

    def pick(phase: Tensor) -> Tensor:
        index = phase.reshape(*phase.shape, 1, 1, 1).expand(*phase.shape, 1, *residuals.shape[-2:])
        return torch.take_along_dim(residuals, index, dim=-3).squeeze(-3)

    g = gamma.unsqueeze(-1)
    return shared + (1.0 - g) * pick(current) + g * pick(next_phase(current, graph))
