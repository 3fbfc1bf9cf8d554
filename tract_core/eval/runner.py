"""Run many trials on a backend (:mod:`tract_core.backend`) with one progress bar.

Each worker process owns one :class:`TrialWorker`: its own environments, one per policy camera
size and set of views (MuJoCo and its GL context cannot cross processes), and each checkpoint
loaded once, on first use, then reused for every trial of every variant that runs it (T_P, T_R
and T_F share one). Torch runs one intra-op thread per worker, so W workers use W cores. Rows come
back in the order of the specs, whatever finishes first.

A worker writes a trial's recording and boards into the output directory where it sees the
driver's (a marker file the driver leaves there says so); elsewhere it writes them into a scratch
directory and returns their bytes, which the driver writes.
"""

from __future__ import annotations

import secrets
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from tract_core.backend import Backend, LocalBackend, Shipped, local_path, scratch_dir, track
from tract_core.eval.checkpoints import LoadedPolicy, checkpoint_dir, load_policy
from tract_core.eval.protocol import EvalConfig, TrialSpec
from tract_core.eval.trial import BOARDS, RECORDINGS, run_trial
from tract_core.runtime import ARCH_FOR_VARIANT
from tract_core.sim.env import EnvConfig, WipeEnv

PolicyLoader = Callable[[Path], LoadedPolicy]
MARKER = ".tract-sweep"  # in the output directory while a sweep runs; holds the sweep's token
FILE_COLUMNS = ("recording", "board_start", "board_end")  # row columns naming a trial's own files


@dataclass
class TrialResult:
    row: dict  # the trial's trials.parquet row
    files: dict[str, bytes] = field(default_factory=dict)  # output-relative path -> bytes, if not written


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C during a sweep: the rows of the trials that finished, in spec order."""

    def __init__(self, rows: list[dict]) -> None:
        super().__init__(f"{len(rows)} trials finished")
        self.rows = rows


class TrialWorker:
    """Environments and policies of one process; :meth:`run` plays one trial.

    ``token`` None: this process writes into ``out_dir``. Otherwise it does so only if ``out_dir``
    holds the driver's :data:`MARKER` with that token."""

    def __init__(
        self,
        config: EvalConfig,
        checkpoint_root: Path | Shipped,
        out_dir: Path,
        loader: PolicyLoader = load_policy,
        token: str | None = None,
    ) -> None:
        self.config, self.root, self.out_dir, self.loader, self.token = (
            config,
            checkpoint_root,
            Path(out_dir),
            loader,
            token,
        )
        self._local_root: Path | None = None
        self._write_dir: Path | None = None
        self._policies: dict[str, LoadedPolicy] = {}
        self._envs: dict[tuple[int, tuple[str, ...]], WipeEnv] = {}

    def policy(self, variant: str) -> LoadedPolicy:
        arch = ARCH_FOR_VARIANT[variant]
        if arch not in self._policies:
            if self._local_root is None:
                self._local_root = local_path(self.root)
            self._policies[arch] = self.loader(checkpoint_dir(self._local_root, variant))
        return self._policies[arch]

    def env(self, loaded: LoadedPolicy) -> WipeEnv:
        """One environment per policy camera size and views, with the protocol's time limit as its
        truncation."""
        key = (loaded.image_size, loaded.cameras)
        if key not in self._envs:
            limit = round(self.config.time_limit_s * EnvConfig().tick_hz)
            self._envs[key] = WipeEnv(loaded.env_config(time_limit=limit))
        return self._envs[key]

    def write_dir(self) -> Path:
        if self._write_dir is None:
            marker = self.out_dir / MARKER
            shared = self.token is None or (marker.is_file() and marker.read_text() == self.token)
            self._write_dir = self.out_dir if shared else scratch_dir("tract-trial-")
        return self._write_dir

    def run(self, spec: TrialSpec) -> TrialResult:
        loaded = self.policy(spec.variant)
        loop = loaded.loop(self.env(loaded), spec.variant)
        out = self.write_dir()
        driver_root = self.root.path if isinstance(self.root, Shipped) else self.root
        checkpoint = str(checkpoint_dir(driver_root, spec.variant))  # the driver's path, wherever it loaded
        row = run_trial(loop, spec, self.config, out, checkpoint=checkpoint)
        if out == self.out_dir:
            return TrialResult(row)
        rels = [row[k] for k in FILE_COLUMNS if row[k] is not None]
        files = {rel: (out / rel).read_bytes() for rel in rels}
        for rel in rels:
            (out / rel).unlink()
        return TrialResult(row, files)

    __call__ = run  # the backend's job

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()


def discard_unfinished(out_dir: Path, rows: list[dict]) -> None:
    """Remove recordings and boards that no finished row names (trials cut off by Ctrl-C)."""
    kept = {row[k] for row in rows for k in FILE_COLUMNS}
    for sub in (RECORDINGS, BOARDS):
        for f in (out_dir / sub).glob("*") if (out_dir / sub).is_dir() else ():
            if str(f.relative_to(out_dir)) not in kept:
                shutil.rmtree(f) if f.is_dir() else f.unlink()


def run_trials(
    specs: list[TrialSpec],
    config: EvalConfig,
    checkpoint_root: Path,
    out_dir: Path,
    backend: Backend | None = None,
    progress: bool = True,
    loader: PolicyLoader = load_policy,
) -> list[dict]:
    """Every spec's trials.parquet row, in spec order (default backend: this process).
    ``loader`` must be picklable on any other backend. Ctrl-C raises :class:`SweepInterrupted`."""
    backend = backend or LocalBackend()
    out_dir = Path(out_dir)
    token = None if backend.shared_storage else secrets.token_hex(16)
    if token is not None:
        (out_dir / MARKER).write_text(token)
    archs = sorted({ARCH_FOR_VARIANT[s.variant] for s in specs})  # ship only the checkpoints it runs
    worker = TrialWorker(config, backend.ship(checkpoint_root, archs), out_dir, loader, token)
    rows: dict[int, dict] = {}
    tally = {"done": 0, "ok": 0}

    def describe(result: TrialResult) -> str:
        tally["done"] += 1
        tally["ok"] += bool(result.row["success"])
        row = result.row
        return f"{row['trial_id']}: {row['end_reason']}; success {tally['ok']}/{tally['done']}"

    try:
        for done in track(backend.run(worker, specs), len(specs), "trials", "trial", progress, describe):
            result: TrialResult = done.value
            for rel, data in result.files.items():
                (out_dir / rel).parent.mkdir(parents=True, exist_ok=True)
                (out_dir / rel).write_bytes(data)
            rows[done.index] = result.row
    except KeyboardInterrupt as exc:
        raise SweepInterrupted([rows[i] for i in sorted(rows)]) from exc
    finally:
        if token is not None:
            (out_dir / MARKER).unlink(missing_ok=True)
    return [rows[i] for i in range(len(specs))]
