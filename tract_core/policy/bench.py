"""`tract bench policy`: batch-1 control-tick latency and training throughput of every arch.

A tick is what the control loop asks of the policy once per 30 Hz tick: ``observe`` (encode both
views, advance h_ep, phase evidence) then ``generate`` (decode the chunk), through TractPolicy on
the default-sized models. Latency does not depend on the weights, so freshly initialised models
are timed. Archs are timed round-robin, so that load from other processes on a shared machine
falls on all of them alike; wall time and this thread's CPU time are both reported (the latter is
what the tick costs when it has a core to itself). Training throughput is full
forward/backward/AdamW steps on toy windows cut by the trainer's window builder.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from tract_core.errors import UsageError
from tract_core.policy.checkpoint import load_checkpoint, save_checkpoint
from tract_core.policy.config import ARCHS, PolicyConfig
from tract_core.policy.losses import ARCH_STAGES, StageSpec
from tract_core.policy.model import build_model
from tract_core.policy.runtime_policy import CPU_THREADS, TractPolicy
from tract_core.policy.synthetic import draw_batch, synthetic_dataset

TICKS = 300
WARMUP = 30
TRAIN_BATCH = 32  # ticks per step: 32 windows of 1 tick (N0, manager) or 8 windows of 4 (N1-N3)
TRAIN_SEQ = 4
TRAIN_STEPS = 4
TRAIN_THREADS = 1  # as `tract train --threads 1`: two threads contend badly on a shared 2-core box


def _percentiles(ms: list[float]) -> dict[str, float]:
    a = np.asarray(ms)
    return {"p50": round(float(np.percentile(a, 50)), 3), "p99": round(float(np.percentile(a, 99)), 3)}


def _latency(policies: dict[str, TractPolicy], data, repeats: int) -> dict[str, dict]:
    ep = data.episodes[0]
    frames = []
    for t in range(WARMUP + TICKS):
        i = t % len(ep.phase)
        views = {
            c: np.ascontiguousarray(ep.images[i, v].transpose(1, 2, 0))
            for v, c in enumerate(data.cfg.cameras)
        }
        frames.append(({"pixels": views, "agent_pos": np.zeros(13, np.float32)}, int(ep.phase[i])))
    history = np.zeros((10, 7))
    wall: dict[str, list[float]] = {a: [] for a in policies}
    cpu: dict[str, list[float]] = {a: [] for a in policies}
    for _ in range(repeats):
        for arch, policy in policies.items():
            policy.reset()
            for t, (obs, phase) in enumerate(frames):
                w0, c0 = time.perf_counter(), time.thread_time()
                policy.observe(obs, history, phase)
                policy.generate(phase)
                if t >= WARMUP:
                    wall[arch].append((time.perf_counter() - w0) * 1e3)
                    cpu[arch].append((time.thread_time() - c0) * 1e3)
    return {a: {"tick_wall_ms": _percentiles(wall[a]), "tick_cpu_ms": _percentiles(cpu[a])} for a in policies}


def _train_throughput(arch: str, seed: int, image_size: int) -> dict[str, float]:
    data, cfg = synthetic_dataset(PolicyConfig(arch=arch, image_size=image_size), episodes=2, seed=seed)
    model = build_model(cfg).train()
    rng = np.random.default_rng(seed)
    out = {}
    for stage in ARCH_STAGES[arch]:
        seq = 1 if stage in ("N0", "manager") else TRAIN_SEQ
        params = model.manager_parameters() if stage == "manager" else model.nominal_parameters()
        opt = torch.optim.AdamW(params, lr=1e-4)
        spec = StageSpec.preset(stage, arch, 1.0, cfg.rework_evidence)
        batch = draw_batch(data, TRAIN_BATCH // seq, seq, rng)
        elapsed = 0.0
        for step in range(TRAIN_STEPS + 1):
            t0 = time.perf_counter()
            loss = model.compute_losses(batch, spec)["total"]
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if step:  # the first step allocates the optimizer state
                elapsed += time.perf_counter() - t0
        out[stage] = round(TRAIN_BATCH * TRAIN_STEPS / elapsed, 1)
    return out


class _ReplayEnv:
    """Feeds a recorded episode back to the control loop: the world without simulating it."""

    def __init__(self, config, frames: list[tuple[dict, dict]]) -> None:
        self.config, self._frames, self._i = config, frames, 0

    def reset(self, seed=None, options=None) -> tuple[dict, dict]:
        self._i = 0
        return self._frames[0]

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict]:
        self._i += 1
        obs, info = self._frames[self._i]
        return obs, 0.0, False, self._i == len(self._frames) - 1, info


def _snapshot(obs: dict, info: dict) -> tuple[dict, dict]:
    pixels = {c: im.copy() for c, im in obs["pixels"].items()}  # the env reuses its frame buffers
    return {"pixels": pixels, "agent_pos": obs["agent_pos"].copy()}, dict(info)


def _control_tick(ticks: int, seed: int, root: Path) -> dict:
    """One whole control tick of T_F: policy + Manager + ensemble + integrator + the loop's records.

    The TRACT checkpoint under ``root`` drives the real loop on the real scene (so the integrator sees real
    motion). ``in_loop`` times each tick with the environment's own step subtracted, on the core that
    also simulates the world: physics and rendering evict the policy's weights from the caches every
    tick. ``replayed`` feeds the recorded observations back to a fresh loop and times the same ticks
    without the simulator in between, which is the tick a robot's controller runs when the world is
    real. The replay makes the same decisions, so its commands must equal the first pass's.
    """
    from tract_core.eval.checkpoints import checkpoint_dir, load_policy
    from tract_core.sim.env import WipeEnv

    loaded = load_policy(checkpoint_dir(root, "TF"), device="cpu")
    env = WipeEnv(loaded.env_config(time_limit=ticks + 1))
    loop = loaded.loop(env, "TF")
    env_step, stepped, frames = env.step, [], []

    def timed_step(action: np.ndarray):
        t0 = time.perf_counter()
        out = env_step(action)
        stepped.append(time.perf_counter() - t0)
        frames.append(_snapshot(out[0], out[4]))
        return out

    env.step = timed_step
    loop.reset(seed=seed)
    frames.append(_snapshot(loop.obs, loop.info))
    total, commands = [], []
    while not loop.done:
        t0 = time.perf_counter()
        commands.append(loop.tick().command)
        total.append(time.perf_counter() - t0)
    env.close()
    in_loop = (np.array(total) - np.array(stepped))[WARMUP:] * 1e3

    loop = loaded.loop(_ReplayEnv(env.config, frames), "TF")  # reset restarts the policy's state
    loop.reset(seed=seed)
    replayed = []
    for want in commands:
        t0 = time.perf_counter()
        got = loop.tick().command
        replayed.append(time.perf_counter() - t0)
        if not np.allclose(got, want, atol=1e-6):
            raise RuntimeError("the replayed loop diverged from the simulated one")
    return {
        "ticks": len(in_loop),
        "in_loop": _percentiles(list(in_loop)),
        "replayed": _percentiles([x * 1e3 for x in replayed[WARMUP:]]),
    }


def view_subset(src: Path, dst: Path, cameras: tuple[str, ...]) -> Path:
    """The checkpoint at ``src`` restricted to ``cameras``, written to ``dst``.

    The encoder's CNN is shared by every view, so only the view embeddings are per view: the kept
    views keep theirs and every other weight stays as it is. Tick latency depends on how many views
    are encoded, not on the weights, so this times what the same model trained on that view set
    costs, side by side with the checkpoint it comes from.
    """
    model, cfg, extra = load_checkpoint(src)
    if not cameras or not set(cameras) <= set(cfg.cameras):
        raise UsageError(f"--baseline-views must name some of {list(cfg.cameras)}, got {list(cameras)}")
    try:
        sub_cfg = replace(cfg, cameras=tuple(cameras))
    except ValueError as exc:
        raise UsageError(f"--baseline-views {','.join(cameras)}: {exc}") from exc
    keep = [cfg.cameras.index(c) for c in cameras]
    state = model.state_dict()
    state["encoder.view_emb"] = state["encoder.view_emb"][keep]
    sub = build_model(sub_cfg)
    sub.load_state_dict(state, strict=True)
    world = {**extra.get("world", {}), "cameras": list(cameras)}
    return save_checkpoint(dst, sub, sub_cfg, {**extra, "world": world})


def _control_ticks(repeats: int, seed: int, baseline: Path | None) -> dict:
    """``control_tick_TF_ms`` of the shipped checkpoint and, given a baseline root, the baseline's,
    timed in ``repeats`` alternating rounds of TICKS ticks (medians over the rounds), so that load
    from other processes falls on both alike; alone, one round of ``repeats`` x TICKS ticks."""
    from tract_core.eval.checkpoints import default_checkpoint_root

    roots = {"control_tick_TF_ms": default_checkpoint_root()}
    if baseline is not None:
        roots["control_tick_TF_ms_baseline"] = baseline
    rounds, ticks = (repeats, TICKS) if baseline is not None else (1, TICKS * repeats)
    parts: dict[str, list[dict]] = {k: [] for k in roots}
    for _ in range(rounds):
        for key, root in roots.items():
            parts[key].append(_control_tick(ticks, seed, root))
    out = {}
    for key, runs in parts.items():
        out[key] = {
            "checkpoints": str(roots[key]),
            "ticks": sum(r["ticks"] for r in runs),
            **{
                k: {p: round(float(np.median([r[k][p] for r in runs])), 3) for p in ("p50", "p99")}
                for k in ("in_loop", "replayed")
            },
        }
    return out


def bench_policy(args: argparse.Namespace) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        baseline, views = getattr(args, "baseline", None), getattr(args, "baseline_views", None)
        if views:  # before any timing, so that bad views fail at once
            from tract_core.eval.checkpoints import checkpoint_dir, default_checkpoint_root

            baseline = Path(tmp)
            view_subset(
                checkpoint_dir(default_checkpoint_root(), "TF"), checkpoint_dir(baseline, "TF"), views
            )
        result = _bench_policy(args, baseline)
    if views:
        result["baseline_views"] = list(views)
    return result


def _bench_policy(args: argparse.Namespace, baseline: Path | None) -> dict:
    threads_before = torch.get_num_threads()
    data, _ = synthetic_dataset(PolicyConfig(image_size=args.image_size), episodes=1, seed=args.seed)
    torch.manual_seed(args.seed)
    models = {a: build_model(PolicyConfig(arch=a, image_size=args.image_size)) for a in ARCHS}
    policies = {a: TractPolicy(m, m.cfg, device="cpu") for a, m in models.items()}
    result: dict = {
        "device": "cpu",
        "load_average_1min": round(os.getloadavg()[0], 2),  # the machine is shared: context for wall times
        "threads": {"inference": CPU_THREADS, "training": TRAIN_THREADS},
        "ticks_per_arch": TICKS * args.repeats,
        "targets_ms": {"p50": 5.0, "p99": 10.0},
        "archs": _latency(policies, data, args.repeats),
    }
    result.update(_control_ticks(args.repeats, args.seed, baseline))
    torch.set_num_threads(TRAIN_THREADS)
    for arch, model in models.items():
        nominal = sum(p.numel() for p in model.nominal_parameters())
        manager = sum(p.numel() for p in model.manager_parameters())
        result["archs"][arch]["parameters"] = {"nominal": nominal, "manager": manager}
        result["archs"][arch]["train_samples_per_s"] = _train_throughput(arch, args.seed, args.image_size)
    result["train_samples"] = f"window ticks per second, {TRAIN_BATCH} per step, forward+backward+AdamW"
    torch.set_num_threads(threads_before)
    return result
