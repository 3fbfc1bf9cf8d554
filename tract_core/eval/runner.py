"""Run many trials, in this process or in spawned worker processes, with a progress bar.

Each worker owns one :class:`TrialWorker`: its own environments, one per policy camera size and
set of views (MuJoCo and its GL context cannot cross processes), and each checkpoint loaded once,
on first use, then reused for every trial of every variant that runs it (T_P, T_R and T_F share
one). Torch runs one intra-op thread per worker, so W workers use W cores. Rows come back in the
order of the specs, whatever finishes first.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from tqdm import tqdm

from tract_core.errors import UsageError
from tract_core.eval.checkpoints import LoadedPolicy, checkpoint_dir, load_policy
from tract_core.eval.protocol import EvalConfig, TrialSpec
from tract_core.eval.trial import run_trial
from tract_core.runtime import ARCH_FOR_VARIANT
from tract_core.sim.env import EnvConfig, WipeEnv

PolicyLoader = Callable[[Path], LoadedPolicy]


class TrialWorker:
    """Environments and policies of one process; :meth:`run` plays one trial."""

    def __init__(
        self, config: EvalConfig, checkpoint_root: Path, out_dir: Path, loader: PolicyLoader = load_policy
    ) -> None:
        self.config, self.root, self.out_dir, self.loader = (
            config,
            Path(checkpoint_root),
            Path(out_dir),
            loader,
        )
        self._policies: dict[str, LoadedPolicy] = {}
        self._envs: dict[tuple[int, tuple[str, ...]], WipeEnv] = {}

    def policy(self, variant: str) -> LoadedPolicy:
        arch = ARCH_FOR_VARIANT[variant]
        if arch not in self._policies:
            self._policies[arch] = self.loader(checkpoint_dir(self.root, variant))
        return self._policies[arch]

    def env(self, loaded: LoadedPolicy) -> WipeEnv:
        """One environment per policy camera size and views, with the protocol's time limit as its
        truncation."""
        key = (loaded.image_size, loaded.cameras)
        if key not in self._envs:
            limit = round(self.config.time_limit_s * EnvConfig().tick_hz)
            self._envs[key] = WipeEnv(loaded.env_config(time_limit=limit))
        return self._envs[key]

    def run(self, spec: TrialSpec) -> dict:
        loaded = self.policy(spec.variant)
        loop = loaded.loop(self.env(loaded), spec.variant)
        return run_trial(loop, spec, self.config, self.out_dir, checkpoint=str(loaded.path))

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()


_WORKER: TrialWorker | None = None


def _init_worker(config: EvalConfig, root: Path, out_dir: Path, loader: PolicyLoader) -> None:
    global _WORKER
    _WORKER = TrialWorker(config, root, out_dir, loader)


def _run_in_worker(spec: TrialSpec) -> dict:
    assert _WORKER is not None, "worker not initialised"
    return _WORKER.run(spec)


def check_checkpoints(root: Path, variants: list[str]) -> None:
    """Fail before any trial starts if a variant's checkpoint directory is missing."""
    missing = sorted({str(checkpoint_dir(root, v)) for v in variants if not checkpoint_dir(root, v).is_dir()})
    if missing:
        raise UsageError(f"missing checkpoint directories: {', '.join(missing)} (see `tract train --out`)")


def run_trials(
    specs: list[TrialSpec],
    config: EvalConfig,
    checkpoint_root: Path,
    out_dir: Path,
    workers: int = 1,
    progress: bool = True,
    loader: PolicyLoader = load_policy,
) -> list[dict]:
    """Every spec's trials.parquet row, in spec order. ``loader`` must be picklable when workers > 1."""
    if workers < 1:
        raise UsageError(f"--workers must be at least 1, got {workers}")
    rows: dict[int, dict] = {}
    bar = tqdm(total=len(specs), desc="trials", unit="trial", disable=not progress)

    def done(i: int, row: dict) -> None:
        rows[i] = row
        bar.update()
        ok = sum(r["success"] for r in rows.values())
        bar.set_postfix_str(f"{row['trial_id']}: {row['end_reason']}; success {ok}/{len(rows)}")

    try:
        if workers == 1 or len(specs) == 1:
            worker = TrialWorker(config, checkpoint_root, out_dir, loader)
            try:
                for i, spec in enumerate(specs):
                    done(i, worker.run(spec))
            finally:
                worker.close()
        else:
            ctx = mp.get_context("spawn")
            args = (config, checkpoint_root, out_dir, loader)
            with ProcessPoolExecutor(min(workers, len(specs)), ctx, _init_worker, args) as pool:
                futures = {pool.submit(_run_in_worker, s): i for i, s in enumerate(specs)}
                for fut in as_completed(futures):
                    done(futures[fut], fut.result())
    finally:
        bar.close()
    return [rows[i] for i in range(len(specs))]
