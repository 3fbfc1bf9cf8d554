"""Where a sweep's independent tasks run: this process, a local process pool, or a Ray cluster.

A sweep is a *job* applied to each of a list of items (trial specs, episode seeds). The job is a
picklable callable that builds its per-process state (environments, loaded checkpoints) on first
use. The caller builds the items once and writes the outputs once; a backend only decides where
each call runs, and hands back :class:`Done` results as the calls finish, in any order.

- :class:`LocalBackend`: ``workers`` spawned processes (or this process when ``workers`` is 1).
- :class:`RayBackend`: one Ray task per item with a declared CPU (and GPU) need. The job travels
  once through Ray's object store and is kept by each worker process for the rest of the sweep.
  A task whose worker dies is retried by Ray (``max_retries``); an exception the job raises is
  not retried, it fails the sweep. Ray is an optional extra (``pip install tract[ray]``).

Stopping the iteration early (Ctrl-C, an error) cancels every task that has not finished.
:func:`track` shows the one progress bar, :func:`in_order` releases results in item order.
Directories the job reads go through :meth:`LocalBackend.ship` / :meth:`RayBackend.ship`: a
worker reads the driver's path where it sees the same files there, else an unpacked copy that
came with the job (:class:`Shipped`).
"""

from __future__ import annotations

import argparse
import atexit
import hashlib
import io
import multiprocessing as mp
import shutil
import tarfile
import tempfile
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Generic, Protocol, TypeVar

from tqdm import tqdm

from tract_core.errors import UsageError

T = TypeVar("T")
R = TypeVar("R")
Job = Callable[[T], R]
BACKENDS = ("local", "ray")


@dataclass(frozen=True)
class Done(Generic[R]):
    index: int  # position of the item in the list the sweep was given
    value: R
    attempts: int = 1  # more than 1 when Ray re-ran the task after its worker died


class Backend(Protocol):
    shared_storage: bool  # every worker sees the driver's files at the driver's paths

    def run(self, job: Job, items: Sequence[Any]) -> Iterator[Done]: ...

    def ship(self, path: Path, only: Sequence[str] = ()) -> Path | Shipped: ...


def track(
    done: Iterator[Done[R]],
    total: int,
    desc: str,
    unit: str,
    enabled: bool = True,
    describe: Callable[[R], str] | None = None,
) -> Iterator[Done[R]]:
    """``done`` through one progress bar: items finished of ``total``, ``describe``'s note on the
    latest, and how many tasks were re-run after their worker died."""
    retries = 0
    with tqdm(total=total, desc=desc, unit=unit, disable=not enabled) as bar:
        for d in done:
            retries += d.attempts - 1
            notes = ([describe(d.value)] if describe else []) + ([f"retried {retries}"] if retries else [])
            bar.update()
            bar.set_postfix_str("; ".join(notes))
            yield d


def in_order(done: Iterator[Done[R]]) -> Iterator[R]:
    """The values of ``done`` in item order, each as soon as every earlier one has arrived."""
    waiting: dict[int, R] = {}
    nxt = 0
    for d in done:
        waiting[d.index] = d.value
        while nxt in waiting:
            yield waiting.pop(nxt)
            nxt += 1


# --- directories the job reads ---------------------------------------------------------------


def fingerprint(path: Path, only: Sequence[str] = ()) -> str:
    """Names, sizes and modification times of every file under ``path`` (or its entries ``only``):
    equal on shared storage."""
    h = hashlib.sha256()
    tops = [Path(path) / name for name in only] or [Path(path)]
    for f in sorted(p for top in tops for p in top.rglob("*") if p.is_file()):
        st = f.stat()
        h.update(f"{f.relative_to(path)}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return h.hexdigest()


@dataclass(frozen=True)
class Shipped:
    """A driver directory as a worker reaches it: the driver's own path where the worker sees the
    same files (shared storage), else its files, carried in the job and unpacked by :meth:`local`."""

    path: Path  # on the driver
    only: tuple[str, ...]  # the entries of ``path`` the job reads (empty: all of it)
    digest: str  # :func:`fingerprint` of them on the driver
    archive: bytes = field(repr=False)  # tar of them

    @classmethod
    def of(cls, path: Path, only: Sequence[str] = ()) -> Shipped:
        buf = io.BytesIO()
        with tarfile.open(fileobj=buf, mode="w") as tar:
            for name in only or ["."]:
                tar.add(Path(path) / name, arcname=name)
        return cls(Path(path), tuple(only), fingerprint(path, only), buf.getvalue())

    def local(self) -> Path:
        if self.path.is_dir() and fingerprint(self.path, self.only) == self.digest:
            return self.path
        copy = scratch_dir("tract-shipped-")
        with tarfile.open(fileobj=io.BytesIO(self.archive)) as tar:
            tar.extractall(copy, filter="data")
        return copy


def scratch_dir(prefix: str) -> Path:
    """A new directory of this process, removed when it exits."""
    path = Path(tempfile.mkdtemp(prefix=prefix))
    atexit.register(shutil.rmtree, path, ignore_errors=True)
    return path


def local_path(path: Path | Shipped) -> Path:
    """Where this process reads ``path`` (a :class:`Shipped` resolves once per call: cache it)."""
    return path.local() if isinstance(path, Shipped) else Path(path)


# --- local process pool ----------------------------------------------------------------------

_POOL_JOB: Job | None = None


def _install(job: Job) -> None:
    global _POOL_JOB
    _POOL_JOB = job


def _call_installed(item: Any) -> Any:
    assert _POOL_JOB is not None, "worker not initialised"
    return _POOL_JOB(item)


@dataclass(frozen=True)
class LocalBackend:
    """``workers`` spawned processes (MuJoCo's GL context cannot be forked); 1 runs in this process."""

    workers: int = 1
    shared_storage: ClassVar[bool] = True

    def ship(self, path: Path, only: Sequence[str] = ()) -> Path:
        return Path(path)  # every worker is on this machine

    def run(self, job: Job, items: Sequence[Any]) -> Iterator[Done]:
        if self.workers == 1 or len(items) == 1:
            try:
                for i, item in enumerate(items):
                    yield Done(i, job(item))
            finally:
                if hasattr(job, "close"):
                    job.close()
            return
        pool = ProcessPoolExecutor(min(self.workers, len(items)), mp.get_context("spawn"), _install, (job,))
        finished = False
        try:
            futures = {pool.submit(_call_installed, item): i for i, item in enumerate(items)}
            for fut in as_completed(futures):
                yield Done(futures[fut], fut.result())
            finished = True
        finally:
            pool.shutdown(wait=finished, cancel_futures=True)


# --- Ray -------------------------------------------------------------------------------------

_RAY_JOB: tuple[str, Job] | None = None  # (object id, job) of the sweep this worker process serves


def _ray_call(box: list, item: Any) -> tuple[Any, int]:
    """One Ray task: the item's result and the attempt that produced it (1 unless retried).

    ``box`` holds the job's ObjectRef inside a list, so Ray does not fetch and deserialize the job
    for every task; the worker fetches it once."""
    import ray

    global _RAY_JOB
    ref = box[0]
    if _RAY_JOB is None or _RAY_JOB[0] != ref.hex():
        _RAY_JOB = (ref.hex(), ray.get(ref))
    # Ray's public runtime context does not expose the attempt number; the core worker does.
    attempt = ray._private.worker.global_worker.core_worker.get_current_task_attempt_number()
    return _RAY_JOB[1](item), attempt + 1


def import_ray() -> Any:
    """The ``ray`` module, or a UsageError naming the extra that installs it."""
    try:
        import ray
    except ImportError as exc:
        raise UsageError("--backend ray needs Ray: pip install 'tract[ray]'") from exc
    return ray


@dataclass(frozen=True)
class RayBackend:
    """One Ray task per item. ``address`` None starts a local Ray instance with ``local_cpus`` CPUs;
    ``auto`` or ``HOST:PORT`` joins a running cluster."""

    address: str | None = None
    local_cpus: int | None = None
    num_cpus: float = 1.0  # per task: a trial or episode runs one simulation and one torch thread
    num_gpus: float = 0.0  # per task: a policy sees a GPU only if its task declares one
    max_retries: int = 3  # re-runs of a task whose worker process or node died
    shared_storage: ClassVar[bool] = False  # each worker finds out (Shipped, the eval marker)

    def ship(self, path: Path, only: Sequence[str] = ()) -> Shipped:
        return Shipped.of(path, only)

    def run(self, job: Job, items: Sequence[Any]) -> Iterator[Done]:
        ray = import_ray()
        started = not ray.is_initialized()
        if started:
            cpus = self.local_cpus if self.address is None else None
            # Worker output would break the one progress bar; a failed task's error still reaches us.
            ray.init(address=self.address, num_cpus=cpus, log_to_driver=False, include_dashboard=False)
        try:
            task = ray.remote(_ray_call).options(
                num_cpus=self.num_cpus,
                num_gpus=self.num_gpus,
                max_retries=self.max_retries,
                retry_exceptions=False,
            )
            box = [ray.put(job)]
            index = {task.remote(box, item): i for i, item in enumerate(items)}
            pending = list(index)
            try:
                while pending:
                    ready, pending = ray.wait(pending, num_returns=1)
                    value, attempts = ray.get(ready[0])
                    yield Done(index[ready[0]], value, attempts)
            finally:
                for ref in pending:
                    ray.cancel(ref, force=True)
        finally:
            if started:
                ray.shutdown()


# --- command line ----------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser, what: str) -> None:
    """``--backend``, ``--address`` and ``--workers`` for a command that runs many ``what``."""
    parser.add_argument(
        "--backend", choices=BACKENDS, default="local", help="local process pool (default) or Ray"
    )
    parser.add_argument(
        "--address",
        default=None,
        help="Ray cluster to join: auto (the running one) or HOST:PORT (default: start a local instance)",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=1,
        help=f"parallel {what} on this machine: pool processes, or the CPUs of a local Ray instance "
        "(default 1)",
    )


def from_args(args: argparse.Namespace, num_gpus: float = 0.0) -> LocalBackend | RayBackend:
    """The backend :func:`add_arguments`' options name; ``num_gpus`` per task (Ray only)."""
    if args.workers < 1:
        raise UsageError(f"--workers must be at least 1, got {args.workers}")
    if args.backend == "local":
        for flag, given in (("--address", args.address is not None), ("--gpus-per-trial", num_gpus > 0)):
            if given:
                raise UsageError(f"{flag} needs --backend ray")
        return LocalBackend(args.workers)
    import_ray()
    return RayBackend(args.address, local_cpus=args.workers, num_gpus=num_gpus)
