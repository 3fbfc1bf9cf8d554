"""`--backend ray` on a real Ray cluster: a head and a separate worker node, started with `ray start`.

Ray swaps a loopback address for the host's interface address, and tests may only send traffic to
loopback, so the cluster, and every driver that talks to it, runs inside a network namespace this
module creates, where ``lo`` is the only interface (``unshare -n``, entered with ``nsenter``).
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import polars as pl
import psutil
import pytest

from tract_core.cli import main
from tract_core.data.lerobot import LeRobotDataset
from tract_core.eval.bench import untrained_checkpoints

pytestmark = [
    pytest.mark.slow,
    pytest.mark.timeout(1800),  # the cluster's start counts towards the first test
    pytest.mark.skipif(
        os.geteuid() != 0 or not (shutil.which("unshare") and shutil.which("nsenter")),
        reason="a network namespace needs root, unshare and nsenter",
    ),
]

PORT = 6379  # the namespace is new, so any port is free
ADDRESS = f"127.0.0.1:{PORT}"
TASK_TITLE = "ray::_ray_call"  # the process title of a Ray worker while it runs one of our tasks
BIN = Path(sys.executable).parent
EVAL = ["eval", "--variants", "TF,TR", "--trials", "2", "--seed", "3", "--time-limit", "2"]


class Cluster:
    """A network namespace holding a Ray head and one worker node, each with one CPU."""

    def __init__(self, tmp: Path) -> None:
        self.holder = subprocess.Popen(
            ["unshare", "-n", "sh", "-c", "ip link set lo up && echo up && exec sleep infinity"],
            stdout=subprocess.PIPE,
            text=True,
        )
        assert self.holder.stdout.readline().strip() == "up"
        self.netns = os.readlink(f"/proc/{self.holder.pid}/ns/net")
        # Sockets live under Ray's temp dir, whose path must stay short.
        self.ray_tmp = Path(tempfile.mkdtemp(prefix="tract-ray-", dir="/tmp"))
        token = tmp / "ray_token"
        token.write_text(secrets.token_hex(32))
        self.env = {
            **os.environ,
            "RAY_AUTH_TOKEN_PATH": str(token),
            "RAY_USAGE_STATS_ENABLED": "0",
            "PATH": f"{BIN}:{os.environ['PATH']}",
        }
        self.nodes: list[str] = []

    def start(self) -> None:
        self.head = self.start_node(["--head", f"--port={PORT}", "--include-dashboard=false"], 1)
        self.worker = self.start_node([f"--address={ADDRESS}"], 2)
        self.nodes = self.wait_nodes(2)

    def start_node(self, args: list[str], alive: int, tries: int = 5) -> subprocess.Popen:
        """`ray start --block` until ``alive`` nodes are. On a loaded machine a raylet can give up on
        its agents after a fixed 15 s and exit (ray#65983); then the node is started again."""
        common = ["--num-cpus=1", "--block", f"--temp-dir={self.ray_tmp}", "--disable-usage-stats"]
        for _ in range(tries):
            node = self.popen(["ray", "start", *args, *common])
            if len(self.wait_nodes(alive, node)) >= alive:
                return node
            node.wait()
        raise RuntimeError(f"ray start {' '.join(args)} failed {tries} times")

    def popen(self, cmd: list[str], **kw) -> subprocess.Popen:
        ns = ["nsenter", f"--net=/proc/{self.holder.pid}/ns/net", "--"]
        kw.setdefault("stdout", subprocess.DEVNULL)
        kw.setdefault("stderr", subprocess.DEVNULL)
        return subprocess.Popen([*ns, *cmd], env=self.env, **kw)

    def run(self, cmd: list[str], timeout: float = 900) -> subprocess.CompletedProcess:
        proc = self.popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            out, err = proc.communicate(timeout=timeout)
        finally:
            proc.kill()  # a no-op once it has exited
        return subprocess.CompletedProcess(cmd, proc.returncode, out, err)

    def wait_nodes(self, n: int, node: subprocess.Popen | None = None, timeout: float = 900) -> list[str]:
        """The alive nodes' addresses once ``n`` are alive, or once ``node`` has exited."""
        probe = (
            f"import json, ray; ray.init(address={ADDRESS!r}, log_to_driver=False); "
            "print(json.dumps([n['NodeManagerAddress'] for n in ray.nodes() if n['Alive']]))"
        )
        deadline = time.monotonic() + timeout
        nodes: list[str] = []
        while len(nodes) < n and time.monotonic() < deadline and (node is None or node.poll() is None):
            try:
                r = self.run([sys.executable, "-c", probe], timeout=120)
            except subprocess.TimeoutExpired:  # ray.init waits on a head that is not up yet
                continue
            nodes = json.loads(r.stdout.splitlines()[-1]) if r.returncode == 0 and r.stdout else []
        return nodes

    def running_tasks(self, *nodes: subprocess.Popen) -> list[psutil.Process]:
        """The processes running one of our tasks on ``nodes`` (default: both)."""
        found = []
        for p in [c for n in nodes or (self.head, self.worker) for c in psutil.Process(n.pid).children(True)]:
            try:
                if p.cmdline()[:1] and p.cmdline()[0].startswith(TASK_TITLE):
                    found.append(p)
            except psutil.NoSuchProcess:
                pass
        return found

    def close(self) -> None:
        """Stop every process in this namespace, and only those."""
        mine = []
        for p in psutil.process_iter():
            try:
                if p.pid != self.holder.pid and os.readlink(f"/proc/{p.pid}/ns/net") == self.netns:
                    mine.append(p)
            except (OSError, psutil.Error):
                pass
        for p in mine:
            p.terminate()
        _, alive = psutil.wait_procs(mine, timeout=5)
        for p in alive:
            p.kill()
        self.holder.kill()
        self.holder.wait()
        shutil.rmtree(self.ray_tmp, ignore_errors=True)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    pytest.importorskip("ray", reason="Ray is the optional extra tract[ray]")
    c = Cluster(tmp_path_factory.mktemp("ray"))
    try:
        c.start()
        yield c
    finally:
        c.close()


def test_every_node_reports_loopback(cluster):
    assert cluster.nodes == ["127.0.0.1", "127.0.0.1"]


def _tract(*args: str) -> list[str]:
    return [sys.executable, "-m", "tract_core.cli", *args]


def test_eval_survives_a_killed_worker_and_matches_the_local_pool(cluster, tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "argv", list(sys.argv))  # main(argv) rewrites sys.argv
    root = untrained_checkpoints(tmp_path / "ckpt", ("tract",), seed=0)
    common = [*EVAL, "--checkpoints", str(root)]
    assert main([*common, "--out", str(tmp_path / "local"), "--no-progress"]) == 0

    out = tmp_path / "ray"
    sweep = cluster.popen(
        _tract(*common, "--out", str(out), "--backend", "ray", "--address", ADDRESS),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    killed = None
    deadline = time.monotonic() + 900
    while killed is None and sweep.poll() is None and time.monotonic() < deadline:
        tasks = cluster.running_tasks(cluster.worker)
        if tasks:
            killed = tasks[0].pid
            os.kill(killed, signal.SIGKILL)
        time.sleep(0.05)
    _, stderr = sweep.communicate(timeout=1200)
    assert killed is not None, "no trial ran on the worker node"
    assert sweep.returncode == 0, stderr
    assert "retried 1" in stderr  # the progress bar counts the re-run trial

    local, remote = (pl.read_parquet(tmp_path / d / "trials.parquet") for d in ("local", "ray"))
    assert remote["trial_id"].to_list() == local["trial_id"].to_list()
    assert remote["trial_id"].n_unique() == remote.height == 4
    # wall-clock time is the one column that differs, between any two runs
    assert remote.drop("wall_s").equals(local.drop("wall_s"))
    assert (out / "table.md").read_text() == (tmp_path / "local" / "table.md").read_text()
    for row in remote.iter_rows(named=True):
        assert (out / row["recording"]).stat().st_size > 0
        for board in ("board_start", "board_end"):
            assert (out / row[board]).read_bytes() == (tmp_path / "local" / row[board]).read_bytes()
    assert not (out / ".tract-sweep").exists()


def test_demos_on_ray_equal_the_local_pool_and_only_the_driver_writes(cluster, tmp_path):
    args = ["demos", "--episodes", "2", "--seed", "5"]
    local = subprocess.run(_tract(*args, "--out", str(tmp_path / "local")), capture_output=True, text=True)
    assert local.returncode == 0, local.stderr
    r = cluster.run(_tract(*args, "--out", str(tmp_path / "ray"), "--backend", "ray", "--address", ADDRESS))
    assert r.returncode == 0, r.stderr
    a, b = (LeRobotDataset(tmp_path / d) for d in ("local", "ray"))
    assert b.episodes["seed"].to_list() == [5, 6]
    assert a.episodes.equals(b.episodes)
    frames = "data/chunk-000/file-000.parquet"
    assert pl.read_parquet(tmp_path / "local" / frames).equals(pl.read_parquet(tmp_path / "ray" / frames))


def test_ctrl_c_cancels_the_outstanding_trials_and_writes_the_finished_ones(cluster, tmp_path):
    root = untrained_checkpoints(tmp_path / "ckpt", ("tract",), seed=0)
    out = tmp_path / "ray"
    ray_args = ["--out", str(out), "--backend", "ray", "--address", ADDRESS]
    sweep = cluster.popen(
        _tract(*EVAL, "--checkpoints", str(root), *ray_args), stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    bar = b""
    while b" 1/4 " not in bar and sweep.poll() is None:  # the bar counts a trial once its row is in
        bar += os.read(sweep.stderr.fileno(), 4096)
    sweep.send_signal(signal.SIGINT)
    stdout, _ = sweep.communicate(timeout=600)
    assert sweep.returncode == 130
    assert b"interrupted: wrote the outputs of the" in stdout
    trials = pl.read_parquet(out / "trials.parquet")
    assert 1 <= trials.height < 4 and trials["trial_id"].n_unique() == trials.height
    named = set(trials.select("recording", "board_start", "board_end").unpivot()["value"])
    assert {str(p.relative_to(out)) for d in ("recordings", "boards") for p in (out / d).iterdir()} == named
    deadline = time.monotonic() + 60
    while cluster.running_tasks() and time.monotonic() < deadline:  # cancelled, not left running
        time.sleep(0.5)
    assert not cluster.running_tasks()
