"""Training samples cut from episodes on the 30 Hz deployment grid (the batch of docs/training.md).

A sample is L consecutive ticks t0..t0+L-1 of one episode. Per tick t it carries

- the observation (the configured views, normalised 13-D state) and the strictly past executed commands
  h_exec = a_{t-K..t-1} (the recorded actions: in a demonstration what was commanded is what was
  executed), oldest first, with a mask for ticks before the episode start — a_t itself is never in
  h_exec (Eq. 1: a^exec_{<t});
- the expert chunk a*_{t..t+H-1}, its padding mask past the episode end, the route labels
  c_{t+j} (-1 on padding) and the hard boundary target k*_t of Eq. 5 (tract_core.routing);
- the Manager targets. At run time the accepted phase c_{t-1} lags the label after a boundary
  until the Manager accepts it (debounce, thresholds), however long that takes. So c_{t-1} is drawn
  per sample: with d ~ U{0..lag_max}, d = 0 gives the label of the previous tick and d > 0 gives
  the phase of the segment before the current one (the Manager has not yet accepted this segment).
  The advance target is 1 where the label already is n(prev_t) (Eq. 4). With lag_max = 1 half the
  samples are conditioned on the lagging phase, so p_adv is trained as the balanced posterior "the
  true phase is already n(c_{t-1})"; a lag of a few ticks only (the first design) gave ~1 positive
  per 150 frames and a head that never fired.
- the rework target (e_rw, an input of Eq. 5): 1 where the label already is in R(prev_t), and also
  on the ticks of a segment of prev_t's own phase that ends in a rework edge, i.e. the P4
  inspection that sends the tool back to P2. The expert decides that re-wipe on the dirt it sees
  at the inspection, so the evidence is in the present observation. With the first design (1 only
  once the label had switched) the head learnt the return motion instead of the dirt: in closed
  loop, where the policy's P4 chunk heads for the holder, e_rw stayed below 0.02 with 12-36 % of
  the dirt left, and the Manager advanced P4 -> P5. ``rework_label`` says which ticks of such a
  segment are positives: ``"segment"`` every tick (the shipped trunk checkpoints), ``"pose"`` only
  the ticks where the hand holds the pose the segment ends at (within ``pose_tol``): the
  inspection pose, where the expert reads the board. On the lift-off before it the arm hides the
  board, so a label there says nothing the view shows (docs/training.md, "Rework evidence at the
  inspection pose"). The lagged ticks whose label already is the
  rework target (the transport back to the board, with c_{t-1} = P4) are positives only when
  ``rework_on_lag`` is set. By default they are not: with them, the head read the motion back to
  the board instead of the dirt, so in closed loop a P4 chunk that drifted boardwards raised e_rw
  and the Manager re-wiped a clean board until the time limit (docs/training.md, "Benchmark v3").

- the ink target: log(1 + visible ink [cm²]) of the tick's overhead frame, measured by
  tract_core.sim.inspection (the measurement the expert's re-wipe decision uses), on every tick:
  the dense supervision of the rework evidence's ink reader (policy.phase_heads).

The episode-level context is the causal low-dim prefix (s_τ, a_{τ-1}), τ = 0..t0+L-1, with a zero
command at τ = 0, which the model's h_ep GRU unrolls — the same sequence it sees at run time.
Everything except the lag draw is precomputed once per episode; images stay uint8 in memory.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np
import torch

from tract_core.data.episode import Episode
from tract_core.routing import hard_boundary_target
from tract_core.sim.inspection import visible_ink_cm2
from tract_core.sim.scene import SceneConfig
from tract_core.spaces import ACTION_DIM
from tract_core.task_graph import WIPING_GRAPH, TaskGraph
from tract_core.train.stats import NormStats
from tract_core.world import CAMERAS

REWORK_LABELS = ("segment", "pose")


@dataclass(frozen=True)
class WindowConfig:
    horizon: int = 30  # H
    history: int = 10  # K
    lag_max: int = 1  # d ~ U{0..lag_max}; d > 0 conditions on the previous segment's phase
    rework_on_lag: bool = False  # also 1 on lagged ticks whose label already is the rework target
    rework_label: str = "segment"  # "segment": every tick of a re-wiped segment; "pose": its end pose only
    pose_tol: float = 0.01  # [m] the hand holds its segment's end pose within this distance
    cameras: tuple[str, ...] = CAMERAS

    def __post_init__(self) -> None:
        if self.rework_label not in REWORK_LABELS:
            raise ValueError(f"rework_label must be one of {REWORK_LABELS}, got {self.rework_label!r}")
        if self.pose_tol <= 0:
            raise ValueError("pose_tol must be positive")


@dataclass
class _EpisodeArrays:
    images: np.ndarray  # uint8 [T, V, 3, h, w]
    raw_action: np.ndarray  # [T, 7] in environment units (integrator fitting, safety box)
    raw_state: np.ndarray  # [T, 13] in environment units (integrator fitting: contact force, lead)
    state: np.ndarray  # [T, 13] normalised
    action: np.ndarray  # [T, 7] normalised
    phase: np.ndarray  # [T]
    seg_prev: np.ndarray  # [T] phase of the segment before t's (t's own in the first segment)
    ends_in_rework: np.ndarray  # [T] t's segment is followed by a rework edge (say P4 -> P2)
    at_end_pose: np.ndarray  # [T] the hand is within pose_tol of where t's segment ends
    ink: np.ndarray  # [T] log(1 + visible ink [cm²]) of the overhead frame, NaN without that view
    lowdim: np.ndarray  # [T, 20]: (s_τ, a_{τ-1})
    fut_idx: np.ndarray  # [T, H] clipped indices of t+j
    pad: np.ndarray  # [T, H] t+j past the end
    route: np.ndarray  # [T, H] c_{t+j}, -1 on padding
    k_star: np.ndarray  # [T]
    hist_idx: np.ndarray  # [T, K] indices t-K..t-1, clipped at 0
    hist_mask: np.ndarray  # [T, K] index >= 0


def _segments(phase: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start tick of every segment (run of equal labels) and each tick's segment index."""
    starts = np.flatnonzero(np.r_[True, phase[1:] != phase[:-1]])
    return starts, np.searchsorted(starts, np.arange(len(phase)), side="right") - 1


def segment_predecessor(phase: np.ndarray) -> np.ndarray:
    """For each tick, the label of the segment before the tick's own segment (its own in the first)."""
    starts, seg = _segments(phase)
    return np.r_[phase[0], phase[starts[1:] - 1]][seg]


def segment_ends_in_rework(phase: np.ndarray, rework: np.ndarray) -> np.ndarray:
    """For each tick, whether the segment after the tick's own is a rework target of its phase."""
    starts, seg = _segments(phase)
    ends = np.r_[rework[phase[starts[:-1]], phase[starts[1:]]], False]  # the last segment: no successor
    return ends[seg]


def ink_target(ep: Episode, cameras: tuple[str, ...]) -> np.ndarray:
    """log(1 + visible ink [cm²]) of every overhead frame (the ink term's target), NaN if not a view.

    The board geometry is the fixed scene's; the randomised scene moves only the holder."""
    if "overhead" not in cameras:
        return np.full(len(ep), np.nan, np.float32)
    return np.log1p(visible_ink_cm2(ep.images["overhead"], SceneConfig())).astype(np.float32)


def holds_end_pose(phase: np.ndarray, position: np.ndarray, tol: float) -> np.ndarray:
    """For each tick, whether the hand (``position`` [T, 3], m) is within ``tol`` of its segment's end."""
    starts, seg = _segments(phase)
    last = np.r_[starts[1:], len(phase)] - 1
    return np.linalg.norm(position - position[last[seg]], axis=-1) < tol


def exec_history_indices(T: int, K: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices t-K..t-1 (oldest first) of the strictly past commands of each tick, and their mask."""
    idx = np.arange(T)[:, None] - K + np.arange(K)[None, :]
    return np.maximum(idx, 0), idx >= 0


def phase_tables(graph: TaskGraph) -> tuple[np.ndarray, np.ndarray]:
    """succ[c] = n(c) (-1 when terminal) and rework[c, c'] = c' ∈ R(c)."""
    P = graph.num_phases
    succ = np.array([-1 if graph.is_terminal(c) else graph.successor(c) for c in range(P)])
    rework = np.zeros((P, P), dtype=bool)
    for c in range(P):
        rework[c, list(graph.rework[c])] = True
    return succ, rework


class WindowDataset:
    """All windows of 30 Hz episodes; ``batch`` assembles the model's batch dict.

    ``episodes`` may be a generator: each episode is converted and dropped, so only the cache (not
    the decoded episodes as well) has to fit in memory.
    """

    def __init__(
        self,
        episodes: Iterable[Episode],
        stats: NormStats,
        cfg: WindowConfig = WindowConfig(),
        graph: TaskGraph = WIPING_GRAPH,
    ) -> None:
        self.cfg, self.graph, self.stats = cfg, graph, stats
        self._succ, self._rework = phase_tables(graph)
        self.episodes = [self._arrays(e) for e in episodes]
        if not self.episodes:
            raise ValueError("no episodes")
        self.lengths = np.array([len(e.phase) for e in self.episodes])

    def _arrays(self, ep: Episode) -> _EpisodeArrays:
        H, K, T = self.cfg.horizon, self.cfg.history, len(ep)
        missing = [c for c in self.cfg.cameras if c not in ep.images]
        if missing:
            raise ValueError(f"episode lacks camera(s) {missing}")
        images = np.stack([ep.images[c] for c in self.cfg.cameras], axis=1).transpose(0, 1, 4, 2, 3)
        state = self.stats.norm_state(ep.state)
        action = self.stats.norm_action(ep.action)
        prev_cmd = np.concatenate([np.zeros((1, ACTION_DIM), np.float32), action[:-1]])
        raw = np.arange(T)[:, None] + np.arange(H)[None, :]
        pad = raw >= T
        fut_idx = np.minimum(raw, T - 1)
        phase = ep.phase.astype(np.int64)
        route = np.where(pad, -1, phase[fut_idx])
        k_star = hard_boundary_target(
            torch.from_numpy(route), torch.from_numpy(phase), torch.from_numpy(~pad), self.graph
        ).numpy()
        hist_idx, hist_mask = exec_history_indices(T, K)
        return _EpisodeArrays(
            images=np.ascontiguousarray(images),
            raw_action=ep.action.astype(np.float32),
            raw_state=ep.state.astype(np.float32),
            state=state,
            action=action,
            phase=phase,
            seg_prev=segment_predecessor(phase),
            ends_in_rework=segment_ends_in_rework(phase, self._rework),
            at_end_pose=holds_end_pose(phase, ep.state[:, :3], self.cfg.pose_tol),
            ink=ink_target(ep, self.cfg.cameras),
            lowdim=np.concatenate([state, prev_cmd], axis=1),
            fut_idx=fut_idx,
            pad=pad,
            route=route,
            k_star=k_star.astype(np.int64),
            hist_idx=hist_idx,
            hist_mask=hist_mask,
        )

    def anchors(self, seq_len: int) -> np.ndarray:
        """Every (episode, t0) whose L ticks fit inside the episode: int64 [N, 2]."""
        rows = [
            np.stack([np.full(n - seq_len + 1, e), np.arange(n - seq_len + 1)], axis=1)
            for e, n in enumerate(self.lengths)
            if n >= seq_len
        ]
        if not rows:
            raise ValueError(f"no episode has {seq_len} ticks")
        return np.concatenate(rows).astype(np.int64)

    def batch(self, anchors: np.ndarray, seq_len: int, lags: np.ndarray) -> dict[str, torch.Tensor]:
        """The batch for ``anchors`` [B, 2] with accepted-phase lags ``lags`` [B] (0 = no lag)."""
        parts: dict[str, list[np.ndarray]] = {k: [] for k in _SEQ_KEYS}
        prefixes = []
        for (e, t0), d in zip(anchors, lags, strict=True):
            a = self.episodes[e]
            ticks = np.arange(t0, t0 + seq_len)
            prev = self.lagged_prev(e, ticks, d)
            parts["images"].append(a.images[ticks])
            parts["state"].append(a.state[ticks])
            parts["exec_hist"].append(a.action[a.hist_idx[ticks]])
            parts["exec_mask"].append(a.hist_mask[ticks])
            parts["phase"].append(a.phase[ticks])
            parts["prev_phase"].append(prev)
            parts["actions"].append(a.action[a.fut_idx[ticks]])
            parts["action_pad"].append(a.pad[ticks])
            parts["route_labels"].append(a.route[ticks])
            parts["k_star"].append(a.k_star[ticks])
            parts["advance"].append((a.phase[ticks] == self._succ[prev]).astype(np.float32))
            parts["rework"].append(self.rework_target(e, ticks, prev).astype(np.float32))
            parts["ink"].append(a.ink[ticks])
            prefixes.append(a.lowdim[: t0 + seq_len])
        out = {k: torch.from_numpy(np.stack(v)) for k, v in parts.items()}
        lens = np.array([len(p) for p in prefixes])
        ep_lowdim = np.zeros((len(prefixes), lens.max(), prefixes[0].shape[1]), np.float32)
        for i, p in enumerate(prefixes):
            ep_lowdim[i, : len(p)] = p
        out["ep_lowdim"] = torch.from_numpy(ep_lowdim)
        out["ep_len"] = torch.from_numpy(lens.astype(np.int64))
        return out

    def rework_target(self, e: int, ticks: np.ndarray, prev: np.ndarray) -> np.ndarray:
        """Episode ``e``'s rework target at ``ticks`` given accepted phases ``prev`` (module docstring)."""
        a, label = self.episodes[e], self.episodes[e].phase[ticks]
        rework = (prev == label) & a.ends_in_rework[ticks]
        if self.cfg.rework_label == "pose":
            rework &= a.at_end_pose[ticks]
        if self.cfg.rework_on_lag:
            rework |= self._rework[prev, label]
        return rework

    def lagged_prev(self, e: int, ticks: np.ndarray, lag: int) -> np.ndarray:
        """c_{t-1} at ``ticks`` of episode ``e``: the previous label (lag 0), else the previous segment's."""
        a = self.episodes[e]
        return a.seg_prev[ticks] if lag > 0 else a.phase[np.maximum(ticks - 1, 0)]

    def episode_chunks(self, e: int, chunk: int) -> Iterator[tuple[int, dict[str, torch.Tensor]]]:
        """Episode ``e`` as consecutive unlagged one-sample batches of at most ``chunk`` ticks."""
        T = int(self.lengths[e])
        for t0 in range(0, T, chunk):
            L = min(chunk, T - t0)
            yield t0, self.batch(np.array([[e, t0]]), L, np.zeros(1, np.int64))


_SEQ_KEYS = (
    "images",
    "state",
    "exec_hist",
    "exec_mask",
    "phase",
    "prev_phase",
    "actions",
    "action_pad",
    "route_labels",
    "k_star",
    "advance",
    "rework",
    "ink",
)
