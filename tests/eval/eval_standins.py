"""Stand-in policies for closed-loop tests that need no trained checkpoint.

- :class:`ExpertPolicy`: the scripted expert behind the runtime Policy protocol (a phase-aware,
  unrouted policy, so variant A1). It reads privileged state, which a learned policy never does;
  it exists to check that the evaluation passes a correct procedure: success, no rule hit, no stall.
  Its horizon is one tick, so the temporal ensemble hands its action through unchanged, and its
  phase evidence is the expert's own label (p_adv = 1 while the label is the successor).
- :func:`random_checkpoints`: untrained checkpoints of real architectures (the benchmark's stand-ins),
  for exercising the loading, recording and output path end to end.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from tract_core.eval.bench import untrained_checkpoints
from tract_core.policy.base import Chunk, PhaseEvidence
from tract_core.sim.env import WipeEnv
from tract_core.sim.expert import ScriptedExpert
from tract_core.task_graph import WIPING_GRAPH


class ExpertPolicy:
    horizon = 1
    uses_phase = True
    routed = False

    def __init__(self, env: WipeEnv, info: Callable[[], dict], seed: int = 0) -> None:
        self.env, self.info, self.seed = env, info, seed
        self.reset()

    def reset(self) -> None:
        self.expert = ScriptedExpert(self.env, np.random.default_rng([self.seed, 0x57495045]))
        self.action: np.ndarray | None = None

    def observe(self, obs: dict, exec_history: np.ndarray, prev_phase: int | None) -> PhaseEvidence:
        step = self.expert.act(self.info())
        prev = WIPING_GRAPH.initial if prev_phase is None else prev_phase
        if step is None:  # finished: hold the last pose with the gripper open
            phase = prev
        else:
            self.action, phase = step
        logits = np.full(WIPING_GRAPH.num_phases, -10.0)
        logits[int(phase)] = 10.0
        return PhaseEvidence(
            raw_logits=logits,
            raw_phase=int(phase),
            p_adv=float(int(phase) == WIPING_GRAPH.successor_or_self(prev) != prev),
            e_rw=float(int(phase) in WIPING_GRAPH.rework[prev]),
        )

    def generate(self, phase: int | None) -> Chunk:
        return Chunk(actions=np.asarray(self.action, dtype=float)[None], gamma=None, pi=None)


def random_checkpoints(root: Path, archs: tuple[str, ...] = ("tract",), seed: int = 0) -> Path:
    """``root/<arch>/`` untrained checkpoints (fixed seed), as `tract train` lays them out."""
    return untrained_checkpoints(root, archs, seed=seed)
