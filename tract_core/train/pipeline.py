"""The staged curriculum (paper, Eq. supervision and the paragraph after it; Experiments, Protocol).

    N0        routed nominal training, Eq. (9): oracle routes first, then the oracle-to-predicted gate
              curriculum (gate_mix 0 -> 1, TrainConfig.gate_mix)
    N1..N3    causal-history refinement on L-tick sequences: chunk-7D, overlap and ordinary-TE terms;
              N2 adds the 0.2-weighted hard boundary term, N3 the soft one
    freeze    the nominal generator (encoder, generator, CVAE) and the ordinary TE stop changing
    manager   supervised fitting of A_phase, A_auth and the rework head with their own optimizer
    calibrate offline phase-autoregressive calibration of the Manager (tract_core.train.calibrate)
    integrator σ and per-phase θ, active flags and g_p from the demonstrations (tract_core.integrator)

Which stages an arch trains is ``policy.losses.ARCH_STAGES``; calibration runs for archs with phase
heads, integrator fitting for the archs that deploy it (flat T_U and TRACT T_F). Each stage has a
fresh AdamW over its own parameter set; nominal and Manager parameters never share an optimizer
(:func:`check_optimizer`). Every stage checkpoints under ``OUT/stages/<name>/`` and a rerun resumes.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import psutil
import torch
from torch import Tensor, nn
from torch.nn.parallel import DistributedDataParallel
from tqdm import tqdm

from tract_core.integrator import fit_integrator_params
from tract_core.policy.losses import StageSpec
from tract_core.policy.model import TractModel
from tract_core.train.augment import random_shift
from tract_core.train.calibrate import EpisodeEvidence, calibrate
from tract_core.train.config import TrainConfig
from tract_core.train.distributed import DistContext, barrier, check_replicas, mean_over_ranks
from tract_core.train.rework import fit_rework_head
from tract_core.train.sampler import BatchSchedule
from tract_core.train.state import load_stage_state, load_stage_weights, read_stage_meta, save_stage_state
from tract_core.train.windows import WindowDataset

INTEGRATOR_ARCHS = frozenset({"flat", "tract"})


class MetricsLog:
    """``metrics.jsonl``: one JSON object per logged step (stage, step, lr, gate_mix, every loss term)."""

    def __init__(self, path: Path, enabled: bool) -> None:
        self.path, self.enabled = path, enabled

    def truncate(self, stage: str, from_step: int) -> None:
        """Drop lines a killed run logged for ``stage`` after its last checkpoint (they are redone)."""
        if not self.enabled or not self.path.is_file():
            return
        lines = [ln for ln in self.path.read_text().splitlines() if ln.strip()]
        keep = [ln for ln in lines if not _after(json.loads(ln), stage, from_step)]
        self.path.write_text("".join(f"{ln}\n" for ln in keep))

    def write(self, record: dict) -> None:
        if self.enabled:
            with self.path.open("a") as f:
                f.write(json.dumps(record) + "\n")


def _after(record: dict, stage: str, step: int) -> bool:
    return record.get("stage") == stage and record.get("step", 0) > step


class StepClock:
    """Per-step timing between two log lines: ``step_s`` wall, ``data_s`` wall spent assembling the
    batch (windows, device copy, shift), ``cpu_s`` process CPU time over every thread, and ``steal``,
    the share of the machine's CPU time its hypervisor gave to other guests (vmstat's ``st`` / 100).

    ``cpu_s / step_s`` near the thread count means the process computed the whole step; well below
    it, it waited for another job. Whether stolen time also counts in ``cpu_s`` depends on the
    kernel's accounting (on the 2-core VM it partly does), so a shared host shows in ``steal``.
    """

    def __init__(self) -> None:
        self.steps, self.data_seconds = 0, 0.0
        self.wall, self.cpu, self.host = time.perf_counter(), time.process_time(), _host_cpu()

    def lap(self, steps_done: int) -> dict[str, float]:
        wall, cpu, host = time.perf_counter(), time.process_time(), _host_cpu()
        n, total = max(1, steps_done - self.steps), host[1] - self.host[1]
        out = {"step_s": (wall - self.wall) / n, "data_s": self.data_seconds / n}
        out["cpu_s"] = (cpu - self.cpu) / n
        out["steal"] = (host[0] - self.host[0]) / total if total > 0 else 0.0
        self.steps, self.data_seconds, self.wall, self.cpu, self.host = steps_done, 0.0, wall, cpu, host
        return out


def _host_cpu() -> tuple[float, float]:
    """(stolen, total) CPU seconds of the whole machine since boot; stolen is 0 where the OS has no steal."""
    times = psutil.cpu_times()._asdict()
    return times.get("steal", 0.0), sum(v for k, v in times.items() if not k.startswith("guest"))


@dataclass
class RunContext:
    out: Path
    dist: DistContext
    metrics: MetricsLog
    progress: bool = True


class _Objective(nn.Module):
    """compute_losses as a forward, so DistributedDataParallel sees (and all-reduces) the graph."""

    def __init__(self, model: TractModel) -> None:
        super().__init__()
        self.model = model

    def forward(self, batch: dict[str, Tensor], stage: StageSpec) -> dict[str, Tensor]:
        return self.model.compute_losses(batch, stage)


def stage_parameters(model: TractModel, stage: str) -> list[nn.Parameter]:
    return model.manager_parameters() if stage == "manager" else model.nominal_parameters()


def check_optimizer(optimizer: torch.optim.Optimizer, model: TractModel, stage: str) -> None:
    """Refuse an optimizer that would update parameters of the other set (nominal vs Manager)."""
    own = {id(p) for p in stage_parameters(model, stage)}
    other = {id(p) for p in stage_parameters(model, "N0" if stage == "manager" else "manager")}
    if own & other:
        raise RuntimeError("nominal and Manager parameter sets overlap")
    held = {id(p) for g in optimizer.param_groups for p in g["params"]}
    if held & other or not held <= own:
        raise RuntimeError(f"the {stage} optimizer holds parameters outside its own set")


def _seed(*parts: int) -> int:
    """A torch seed from non-negative integers (run seed, stage, step, rank, purpose)."""
    return int(np.random.SeedSequence(parts).generate_state(1)[0])


def _to_device(batch: dict[str, Tensor], device: torch.device) -> dict[str, Tensor]:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


@torch.no_grad()
def evaluate_stage(
    model: TractModel, data: WindowDataset, cfg: TrainConfig, index: int, device: torch.device, size: int = 32
) -> dict[str, float]:
    """Every term of stage ``index`` on a fixed evaluation batch, as deployed (eval mode, predicted gates).

    The batch is evenly spaced over the stage's windows with lags cycling through 0..lag_max, so the
    values before and after a stage compare like for like (the training losses are per-batch noise).
    """
    sched = cfg.stages[index]
    anchors = data.anchors(sched.seq_len)
    rows = np.linspace(0, len(anchors) - 1, min(size, len(anchors))).round().astype(np.int64)
    lags = np.arange(len(rows)) % (cfg.window.lag_max + 1)
    batch = _to_device(data.batch(anchors[rows], sched.seq_len, lags), device)
    was_training = model.training
    model.eval()
    torch.manual_seed(_seed(cfg.seed, index, 0, 0, 1))
    spec = StageSpec.preset(sched.name, cfg.arch, 1.0, model.cfg.rework_evidence)
    terms = model.compute_losses(batch, spec)
    model.train(was_training)
    return {k: float(v) for k, v in terms.items()}


def _log_eval(
    model: TractModel, data: WindowDataset, cfg: TrainConfig, index: int, ctx: RunContext, step: int
) -> dict:
    values = evaluate_stage(model, data, cfg, index, ctx.dist.device)
    ctx.metrics.write({"stage": cfg.stages[index].name, "step": step, "split": "eval", **values})
    return values


def train_stage(
    model: TractModel, data: WindowDataset, cfg: TrainConfig, index: int, ctx: RunContext
) -> dict:
    """Run (or resume, or skip when done) stage ``cfg.stages[index]``; returns its summary."""
    sched = cfg.stages[index]
    sdir = ctx.out / "stages" / sched.name
    meta = read_stage_meta(sdir)
    if meta is not None and meta["done"]:
        load_stage_weights(sdir, model)
        return json.loads((sdir / "summary.json").read_text())

    params = stage_parameters(model, sched.name)
    own = {id(p) for p in params}
    for p in model.parameters():
        p.requires_grad_(id(p) in own)  # the other set is frozen for this stage
    optimizer = torch.optim.AdamW(params, lr=sched.lr, weight_decay=cfg.weight_decay)
    check_optimizer(optimizer, model, sched.name)
    start = 0 if meta is None else load_stage_state(sdir, model, optimizer)
    before = 0.0 if meta is None else meta.get("seconds")  # None: saved before stages kept their time
    ctx.metrics.truncate(sched.name, start)

    objective: nn.Module = _Objective(model)
    if ctx.dist.world > 1:
        ids = [ctx.dist.device.index] if ctx.dist.device.type == "cuda" else None
        objective = DistributedDataParallel(objective, device_ids=ids, find_unused_parameters=True)
    anchors = data.anchors(sched.seq_len)
    batches = BatchSchedule(len(anchors), sched.batch_size, cfg.seed, index, ctx.dist.rank, ctx.dist.world)
    if start == 0 and ctx.dist.main:
        _log_eval(model, data, cfg, index, ctx, step=0)
    model.train()
    bar = tqdm(
        range(start, sched.steps),
        initial=start,
        total=sched.steps,
        desc=sched.name,
        disable=not (ctx.progress and ctx.dist.main),
    )
    t0, done_here = time.perf_counter(), 0
    clock = StepClock()
    evidence = model.cfg.rework_evidence
    for step in bar:
        lr = cfg.lr(sched.name, step)
        for g in optimizer.param_groups:
            g["lr"] = lr
        spec = StageSpec.preset(sched.name, cfg.arch, cfg.gate_mix(sched.name, step), evidence)
        t_data = time.perf_counter()
        idx, lags = batches.draw(step, cfg.window.lag_max)
        batch = _to_device(data.batch(anchors[idx], sched.seq_len, lags), ctx.dist.device)
        torch.manual_seed(_seed(cfg.seed, index, step, ctx.dist.rank, 0))
        batch["images"] = random_shift(batch["images"], cfg.shift_pixels)
        clock.data_seconds += time.perf_counter() - t_data
        terms = objective(batch, spec)
        optimizer.zero_grad(set_to_none=True)
        terms["total"].backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
        optimizer.step()
        done_here += 1
        if (step + 1) % cfg.log_every == 0 or step + 1 == sched.steps:
            values = {k: float(v.detach()) for k, v in terms.items()}
            values["grad_norm"] = float(grad_norm)
            values.update(clock.lap(done_here))
            values = mean_over_ranks(values, ctx.dist)
            record = {
                "stage": sched.name,
                "step": step + 1,
                "split": "train",
                "lr": lr,
                "gate_mix": spec.gate_mix,
            }
            ctx.metrics.write({**record, **values})
            bar.set_postfix(total=f"{values['total']:.4f}")
        if (step + 1) % cfg.ckpt_every == 0 and step + 1 < sched.steps and ctx.dist.main:
            so_far = None if before is None else before + time.perf_counter() - t0
            save_stage_state(sdir, model, optimizer, step + 1, done=False, seconds=so_far)
    elapsed = time.perf_counter() - t0
    total = None if before is None else before + elapsed
    check_replicas(model, ctx.dist)
    frames = done_here * sched.batch_size * sched.seq_len
    summary = {
        "steps": sched.steps,
        "resumed_at": start,
        "seconds": total,  # the stage's wall time over every run; None if an earlier run did not keep it
        "seconds_this_run": elapsed,
        "samples_per_s": frames / elapsed if elapsed > 0 else None,
        "sequences_per_s": done_here * sched.batch_size / elapsed if elapsed > 0 else None,
        "device": str(ctx.dist.device),
        "world": ctx.dist.world,
    }
    if ctx.dist.main:
        summary["eval"] = _log_eval(model, data, cfg, index, ctx, step=sched.steps)
        sdir.mkdir(parents=True, exist_ok=True)
        (sdir / "summary.json").write_text(json.dumps(summary, indent=2))  # before "done" marks it final
        save_stage_state(sdir, model, optimizer, sched.steps, done=True, seconds=total)
    barrier(ctx.dist)
    return summary


def keep_nominal_stages(
    model: TractModel, source: TractModel, cfg: TrainConfig, summaries: dict, ctx: RunContext
) -> list[str]:
    """Write ``source``'s nominal weights into ``model`` and record every stage before "manager" as
    finished, with the source run's summaries: the state a run of ``cfg`` reaches at the freeze.

    The Manager parameters keep ``model``'s initial values: nominal stages never update them, so
    this is what a full run with the same nominal weights would hand to the Manager stage.
    """
    theirs = source.state_dict()
    mine = model.state_dict()
    model.load_state_dict({k: v if k.startswith("phase_heads.") else theirs[k] for k, v in mine.items()})
    kept = [s.name for s in cfg.stages if s.name != "manager"]
    if ctx.dist.main:
        params = stage_parameters(model, "N0")
        for name in kept:
            sdir = ctx.out / "stages" / name
            sdir.mkdir(parents=True, exist_ok=True)
            (sdir / "summary.json").write_text(json.dumps({**summaries[name], "kept_from": "--init-from"}))
            steps, seconds = summaries[name]["steps"], summaries[name].get("seconds")
            save_stage_state(sdir, model, torch.optim.AdamW(params), steps, done=True, seconds=seconds)
    barrier(ctx.dist)
    return kept


@torch.no_grad()
def collect_evidence(
    model: TractModel, data: WindowDataset, chunk: int, device: torch.device, progress: bool = False
) -> list[EpisodeEvidence]:
    """The trained heads on every training demonstration, p_adv and e_rw for every possible c_{t-1}.

    The nominal encoder runs as deployed (eval mode, ACT's z = 0); h_ep is the causal GRU over the
    episode prefix, read at each tick of the chunk — the same values the runtime carries.
    """
    model.eval()
    heads, P = model.phase_heads, model.cfg.num_phases
    out = []
    for e in tqdm(range(len(data.episodes)), desc="calibration replay", unit="ep", disable=not progress):
        raw, adv, rw = [], [], []
        for _, b in data.episode_chunks(e, chunk):
            b = _to_device(b, device)
            L = b["state"].shape[1]
            images, state = b["images"].flatten(0, 1), b["state"].flatten(0, 1)
            memory = model.encode(images, state, *(b[k].flatten(0, 1) for k in ("exec_hist", "exec_mask")))
            h_ep = heads.episode(b["ep_lowdim"], b["ep_len"], L).flatten(0, 1)
            per_prev = [
                model.evidence(memory, h_ep, torch.full((L,), c, device=device), images, state)
                for c in range(P)
            ]
            raw.append(per_prev[0].phase.argmax(-1).cpu())
            adv.append(torch.stack([torch.sigmoid(p.advance) for p in per_prev], -1).cpu())
            rw.append(torch.stack([torch.sigmoid(p.rework) for p in per_prev], -1).cpu())
        out.append(
            EpisodeEvidence(
                labels=data.episodes[e].phase,
                raw=torch.cat(raw).numpy(),
                p_adv=torch.cat(adv).double().numpy(),
                e_rw=torch.cat(rw).double().numpy(),
            )
        )
    return out


def calibrate_manager(model: TractModel, data: WindowDataset, cfg: TrainConfig, ctx: RunContext) -> dict:
    """Replay + grid search (rank 0) on the demonstrations ``data``.

    Cached in ``OUT/stages/calibration.json``."""
    path = ctx.out / "stages" / "calibration.json"
    if path.is_file():
        return json.loads(path.read_text())
    t0 = time.perf_counter()
    evidence = collect_evidence(model, data, cfg.replay_chunk, ctx.dist.device, ctx.progress)
    t1 = time.perf_counter()
    result = calibrate(evidence, model.cfg.graph, cfg.calibration)
    report = {
        **result.to_dict(),
        "replay_seconds": t1 - t0,
        "search_seconds": time.perf_counter() - t1,
        "history": result.history,
    }
    path.write_text(json.dumps(report, indent=2))
    return report


def fit_integrator(data: WindowDataset) -> dict:
    """Integrator σ and per-phase parameters from the demonstrations on the 30 Hz grid (after the freeze).

    Returns the checkpoint ``extra`` entries: ``integrator`` (``IntegratorConfig.to_dict()``) and
    ``integrator_fit`` (what was measured per phase, ``IntegratorFit.report()``)."""
    actions = np.concatenate([e.raw_action for e in data.episodes])
    states = np.concatenate([e.raw_state for e in data.episodes])
    phases = np.concatenate([e.phase for e in data.episodes])
    episode = np.concatenate([np.full(len(e.phase), i) for i, e in enumerate(data.episodes)])
    fit = fit_integrator_params(actions, states, phases, episode, fps=30.0)
    return {"integrator": fit.config.to_dict(), "integrator_fit": fit.report()}


def run_pipeline(
    model: TractModel,
    data: WindowDataset,
    cfg: TrainConfig,
    ctx: RunContext,
    calib: WindowDataset | None = None,
) -> dict:
    """Every stage of ``cfg.arch`` in order; returns the checkpoint's ``extra`` (rank 0's is complete).

    The Manager is calibrated on ``calib`` when given (held-out demonstrations: `tract train
    --calib-data`), else on the training demonstrations as the paper does.
    """
    summaries = {s.name: train_stage(model, data, cfg, i, ctx) for i, s in enumerate(cfg.stages)}
    for p in model.parameters():
        p.requires_grad_(False)
    model.eval()
    extra: dict = {"training": {"stages": summaries, "config": cfg.to_dict()}}
    if not ctx.dist.main:
        return extra
    if model.phase_heads is not None and model.phase_heads.ink is not None:
        extra["rework_fit"] = fit_rework_head(model, data, cfg.rework_fit, seed=cfg.seed)
    if model.phase_heads is not None:
        report = calibrate_manager(model, calib or data, cfg, ctx)
        extra["manager"] = report["config"]
        extra["calibration"] = {k: v for k, v in report.items() if k != "history"}
    if cfg.arch in INTEGRATOR_ARCHS:
        extra.update(fit_integrator(data))
    return extra
