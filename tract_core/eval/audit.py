"""`tract audit`: frozen replay of a routed checkpoint over the demonstrations (paper, Mechanism audit).

    tract audit --checkpoint DIR --data DIR [--out audit.json] [--episodes N] [--workers W]

Every demonstration frame, resampled onto the 30 Hz grid as for training, is one horizon-H sample.
The policy observes the recorded frames causally (h_ep carried tick to tick, h_exec = the
demonstration's commands strictly before t) and nothing is updated. Per sample:

- the hard boundary target k*_t (Sec. III-C, :func:`tract_core.routing.hard_boundary_target`) from
  the annotated labels of the next H frames; a *crossing chunk* is a sample with k*_t < H;
- the route π_t, γ_t decoded for the annotated phase c_t (teacher-forced, so that the routing
  diagnostics measure the boundary estimator against the k* defined for that phase). A sample is a
  *predicted crossing* if argmax_k π_t(k) < H; crossing precision = TP / predicted, recall = TP / true.
  The route is *monotone* if γ_{t,j+1} >= γ_{t,j} for every j (up to 1e-6);
- the raw proposal c̃_t and the Manager's accepted c_t, with the Manager replayed autoregressively:
  its own accepted c_{t-1} is fed back to the authority head, never the label. Framewise phase
  accuracy compares each with the label.

Per episode, a *completed legal chain* is an accepted sequence that starts in the initial phase,
takes only edges of L(c) and ends in the terminal phase; *illegal transitions* count accepted
changes outside L(c) (zero by construction for the chronological Manager; the raw proposal's own
illegal switches are reported beside it).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
from dataclasses import asdict, dataclass
from itertools import pairwise
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from tract_core.data.episode import Episode
from tract_core.data.lerobot import LeRobotDataset
from tract_core.errors import UsageError
from tract_core.eval.checkpoints import load_policy
from tract_core.manager import PhaseManager, PhaseManagerConfig
from tract_core.policy.runtime_policy import TractPolicy
from tract_core.routing import hard_boundary_target
from tract_core.task_graph import TaskGraph
from tract_core.train.timegrid import to_deployment_grid

PAPER = {
    "samples": 66173,
    "crossing_chunks": 7105,
    "crossing_pct": 10.74,
    "monotone_pct": 100.0,
    "crossing_precision_pct": 99.80,
    "crossing_recall_pct": 83.60,
    "raw_accuracy_pct": 83.83,
    "manager_accuracy_pct": 91.83,
    "legal_chains": "50/50",
    "illegal_transitions": 0,
}


@dataclass(frozen=True)
class EpisodeAudit:
    samples: int
    true_crossings: int
    predicted_crossings: int
    true_positive: int
    monotone: int
    raw_correct: int
    manager_correct: int
    legal_chain: bool
    illegal_transitions: int
    raw_illegal_switches: int
    boundary_abs_error: float  # Σ |argmax π - k*| over true crossings


def boundary_targets(phase: np.ndarray, horizon: int, graph: TaskGraph) -> np.ndarray:
    """k*_t for every frame of one episode, from the labels of frames t..t+H-1 (past the end: invalid)."""
    T = len(phase)
    idx = np.arange(T)[:, None] + np.arange(horizon)[None, :]
    valid = idx < T
    labels = np.where(valid, phase[np.minimum(idx, T - 1)], -1)
    return hard_boundary_target(
        torch.from_numpy(labels), torch.from_numpy(phase.astype(np.int64)), torch.from_numpy(valid), graph
    ).numpy()


def audit_episode(policy: TractPolicy, manager: PhaseManager, ep: Episode, graph: TaskGraph) -> EpisodeAudit:
    """Replay one 30 Hz episode through ``policy`` (a routed TractPolicy) and ``manager``."""
    H, K = policy.horizon, policy.cfg.exec_len
    label = ep.phase.astype(np.int64)
    k_star = boundary_targets(label, H, graph)
    T = len(label)
    k_pred = np.empty(T, dtype=np.int64)
    monotone = np.empty(T, dtype=bool)
    raw = np.empty(T, dtype=np.int64)
    accepted = np.empty(T, dtype=np.int64)
    policy.reset()
    manager.reset()
    for t in range(T):
        obs = {"pixels": {c: ep.images[c][t] for c in policy.cfg.cameras}, "agent_pos": ep.state[t]}
        ev = policy.observe(obs, ep.action[max(0, t - K) : t], manager.phase)
        raw[t] = ev.raw_phase
        accepted[t] = manager.step(ev.raw_phase, ev.p_adv, ev.e_rw, v_tick=True).phase
        chunk = policy.generate(int(label[t]))
        k_pred[t] = int(np.argmax(chunk.pi))
        monotone[t] = bool(np.all(np.diff(chunk.gamma) >= -1e-6))
    true, pred = k_star < H, k_pred < H
    runs = [int(accepted[0])] + [int(b) for a, b in pairwise(accepted) if a != b]
    raw_runs = [int(raw[0])] + [int(b) for a, b in pairwise(raw) if a != b]
    return EpisodeAudit(
        samples=T,
        true_crossings=int(true.sum()),
        predicted_crossings=int(pred.sum()),
        true_positive=int((true & pred).sum()),
        monotone=int(monotone.sum()),
        raw_correct=int((raw == label).sum()),
        manager_correct=int((accepted == label).sum()),
        legal_chain=graph.is_legal_sequence(runs) and graph.is_terminal(runs[-1]),
        illegal_transitions=sum(not graph.is_legal(a, b) for a, b in pairwise(runs)),
        raw_illegal_switches=sum(not graph.is_legal(a, b) for a, b in pairwise(raw_runs)),
        boundary_abs_error=float(np.abs(k_pred - k_star)[true].sum()),
    )


def summarise_audit(episodes: list[EpisodeAudit]) -> dict:
    """Totals and percentages over all episodes (the paper's figures), plus per-episode rows."""
    s = {f: sum(getattr(e, f) for e in episodes) for f in EpisodeAudit.__dataclass_fields__}
    n, true, pred = s["samples"], s["true_crossings"], s["predicted_crossings"]

    def pct(a: float, b: float) -> float | None:
        return round(100.0 * a / b, 2) if b else None

    return {
        "episodes": len(episodes),
        "samples": n,
        "crossing_chunks": true,
        "crossing_pct": pct(true, n),
        "monotone_routes": s["monotone"],
        "monotone_pct": pct(s["monotone"], n),
        "predicted_crossings": pred,
        "crossing_precision_pct": pct(s["true_positive"], pred),
        "crossing_recall_pct": pct(s["true_positive"], true),
        "boundary_mae_on_crossings": round(s["boundary_abs_error"] / true, 3) if true else None,
        "raw_accuracy_pct": pct(s["raw_correct"], n),
        "manager_accuracy_pct": pct(s["manager_correct"], n),
        "legal_chains": f"{sum(e.legal_chain for e in episodes)}/{len(episodes)}",
        "illegal_transitions": s["illegal_transitions"],
        "raw_illegal_switches": s["raw_illegal_switches"],
        "per_episode": [asdict(e) for e in episodes],
    }


def format_audit(result: dict) -> str:
    """The audit beside the paper's figures."""
    rows = [
        (
            "crossing chunks / horizon-30 samples",
            f"{result['crossing_chunks']:,} of {result['samples']:,} = {result['crossing_pct']}%",
            "7,105 of 66,173 = 10.74%",
        ),
        (
            "monotone routes",
            f"{result['monotone_routes']:,} / {result['samples']:,} ({result['monotone_pct']}%)",
            "all (by construction)",
        ),
        (
            "crossing precision / recall",
            f"{result['crossing_precision_pct']} / {result['crossing_recall_pct']}%",
            "99.80 / 83.60%",
        ),
        (
            "phase accuracy raw -> Manager",
            f"{result['raw_accuracy_pct']}% -> {result['manager_accuracy_pct']}%",
            "83.83% -> 91.83%",
        ),
        ("completed legal chains", result["legal_chains"], "50/50"),
        ("illegal transitions (Manager)", str(result["illegal_transitions"]), "0"),
        ("raw proposal's illegal switches", str(result["raw_illegal_switches"]), "not reported"),
    ]
    w0, w1 = max(len(r[0]) for r in rows), max(len(r[1]) for r in rows)
    lines = [f"{'metric':<{w0}}  {'this checkpoint':<{w1}}  paper", "-" * (w0 + w1 + 24)]
    lines += [f"{a:<{w0}}  {b:<{w1}}  {c}" for a, b, c in rows]
    return "\n".join(lines)


def _load(checkpoint: Path, device: str) -> tuple[TractPolicy, PhaseManager, TaskGraph]:
    loaded = load_policy(checkpoint, device)
    policy = loaded.policy
    if not (policy.routed and policy.uses_phase):
        raise UsageError(
            f"{checkpoint} is a {policy.cfg.arch!r} checkpoint; the audit needs a routed 'tract' one"
        )
    graph = policy.cfg.graph
    return policy, PhaseManager(graph, loaded.manager or PhaseManagerConfig()), graph


_STATE: tuple | None = None


def _init(checkpoint: Path, data: Path, device: str) -> None:
    global _STATE
    torch.set_num_threads(1)
    _STATE = (*_load(checkpoint, device), LeRobotDataset(data))


def _audit_index(i: int) -> EpisodeAudit:
    assert _STATE is not None
    policy, manager, graph, ds = _STATE
    return audit_episode(policy, manager, to_deployment_grid(ds.episode(i), float(ds.fps)), graph)


def run_audit(
    checkpoint: Path,
    data: Path,
    episodes: int | None = None,
    workers: int = 1,
    device: str = "auto",
    progress: bool = True,
) -> dict:
    """Audit the first ``episodes`` episodes (all by default); the result is what audit.json holds."""
    if not Path(data).is_dir():
        raise UsageError(f"dataset {data} does not exist")
    ds = LeRobotDataset(data)
    missing = sorted(set(load_policy(checkpoint, "cpu").cameras) - set(ds.cameras))
    if missing:
        raise UsageError(f"dataset {data} has no camera {', '.join(missing)} that {checkpoint} needs")
    n = len(ds) if episodes is None else min(len(ds), episodes)
    if n == 0:
        raise UsageError(f"dataset {data} holds no episodes")
    indices = range(n)
    bar = dict(total=n, desc="audit", unit="episode", disable=not progress)
    if workers == 1:
        _init(checkpoint, data, device)
        rows = [_audit_index(i) for i in tqdm(indices, **bar)]
    else:
        with mp.get_context("spawn").Pool(min(workers, n), _init, (checkpoint, data, device)) as pool:
            rows = list(tqdm(pool.imap(_audit_index, indices), **bar))
    result = summarise_audit(rows)
    return {"checkpoint": str(checkpoint), "data": str(data), **result, "paper": PAPER}


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", type=Path, required=True, help="routed TRACT checkpoint directory")
    parser.add_argument("--data", type=Path, required=True, help="LeRobot v3.0 demonstration dataset")
    parser.add_argument(
        "--out", type=Path, default=Path("audit.json"), help="result file (default audit.json)"
    )
    parser.add_argument("--episodes", type=int, default=None, help="only the first N episodes")
    parser.add_argument("--workers", type=int, default=1, help="parallel worker processes (default 1)")
    parser.add_argument("--device", default="auto", help="auto (CUDA when present), cpu or cuda")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    if args.workers < 1:
        raise UsageError(f"--workers must be at least 1, got {args.workers}")
    if args.episodes is not None and args.episodes < 1:
        raise UsageError(f"--episodes must be at least 1, got {args.episodes}")
    result = run_audit(
        args.checkpoint, args.data, args.episodes, args.workers, args.device, not args.no_progress
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(format_audit(result))
    print(f"wrote {args.out}")
    return 0
