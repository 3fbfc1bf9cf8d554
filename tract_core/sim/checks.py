"""Physics-only checks of Benchmark v2 (no learning): the tables of docs/task.md.

- :func:`expert_table`: the scripted expert's success, wipe and re-wipes per friction and scene.
- :func:`holder_check`: the expert releases the tool ``offset`` off its slot; does the lead-in seat it?
- :func:`visibility_table`: policy pixels that change when residual dirt is erased at the inspection.
- :func:`precondition_table`: nominal demonstrations' commands replayed open loop, with a constant
  extra lead, and through the runtime's integrator, at nominal, perturbed and top-of-range friction.

Every function maps seeds over a spawn-context process pool (MuJoCo cannot cross processes) and
returns a JSON-able dict; ``tract bench expert|holder|visibility|friction`` prints it.
"""

from __future__ import annotations

import multiprocessing as mp
import statistics
from collections.abc import Callable, Iterable
from functools import partial

import numpy as np
from tqdm import tqdm

from tract_core.data.lerobot import rework_count
from tract_core.integrator import (
    Ack,
    Context,
    IntegratorConfig,
    RawChunk,
    ResponseDeficitIntegrator,
    fit_integrator_params,
)
from tract_core.se3 import pose_from_pos_wxyz
from tract_core.sim.env import EnvConfig, WipeEnv
from tract_core.sim.expert import ExpertConfig, ScriptedExpert, run_expert_episode
from tract_core.task_graph import Phase

STUCK_SPEED = 0.01  # [m/s] a pad slower than this while its attractor moves faster is stuck


def map_seeds(job: Callable, items: list, workers: int, desc: str) -> list:
    """``job`` over ``items``, in order, in ``workers`` spawned processes, with a progress bar."""
    if workers <= 1:
        return [job(i) for i in tqdm(items, desc=desc, unit="ep")]
    with mp.get_context("spawn").Pool(min(workers, len(items))) as pool:
        return list(tqdm(pool.imap(job, items), total=len(items), desc=desc, unit="ep"))


def spread(values: Iterable[float], digits: int = 2) -> list[float]:
    """[median, min, max]."""
    v = list(values)
    return [round(statistics.median(v), digits), round(min(v), digits), round(max(v), digits)] if v else []


# ---------------------------------------------------------------------- expert
def _expert_row(job: tuple[int, str, str]) -> dict:
    seed, friction, scene = job
    ep = run_expert_episode(seed, friction, scene=scene, render=False)
    return {**ep.meta, "reworks": rework_count(ep.phase)}


def expert_table(seeds: list[int], frictions: list[str], scenes: list[str], workers: int = 1) -> dict:
    """Success, wipe completion, P4 -> P2 re-wipes and length per (friction, scene)."""
    jobs = [(s, f, sc) for f in frictions for sc in scenes for s in seeds]
    rows = map_seeds(_expert_row, jobs, workers, "expert")
    out = {}
    for f in frictions:
        for sc in scenes:
            g = [r for r, (_, jf, js) in zip(rows, jobs, strict=True) if (jf, js) == (f, sc)]
            out[f"{f}/{sc}"] = {
                "n": len(g),
                "success": sum(r["success"] for r in g),
                "wipe_completion": spread(r["wipe_completion"] for r in g),
                "seeds_with_rework": sum(r["reworks"] > 0 for r in g),
                "reworks": sum(r["reworks"] for r in g),
                "ticks": spread((r["n_ticks"] for r in g), 0),
                "push_max_m": spread((r["push_max"] for r in g), 4),
                "failed_seeds": [r["seed"] for r in g if not r["success"]],
            }
    return {"seeds": [seeds[0], seeds[-1]], "table": out}


# ---------------------------------------------------------------------- holder
def _holder_row(seed: int, offset: float) -> dict:
    ep = run_expert_episode(seed, config=ExpertConfig(release_offset=offset), render=False)
    xy, z, _ = ep.meta["tool_rest_error"]
    return {"seed": seed, "seated": bool(ep.meta["success"]), "xy": xy, "z": z}


def holder_check(seeds: list[int], offset: float = 0.02, workers: int = 1) -> dict:
    """The expert releases the tool ``offset`` off its slot in a random direction (seeded)."""
    rows = map_seeds(partial(_holder_row, offset=offset), seeds, workers, "holder")
    return {
        "offset_m": offset,
        "seated": sum(r["seated"] for r in rows),
        "n": len(rows),
        "final_xy_error_mm": spread((1000 * r["xy"] for r in rows), 1),
        "final_height_error_mm": spread((1000 * r["z"] for r in rows), 1),
        "not_seated": [r["seed"] for r in rows if not r["seated"]],
    }


# ---------------------------------------------------------------------- visibility
def _at_first_inspection(env: WipeEnv, seed: int, friction: str = "nominal") -> np.ndarray:
    """Run the expert on ``env`` until it holds still at its first inspection pose; returns the
    seed's marker mask as drawn at reset."""
    _, info = env.reset(seed=seed, options={"friction": friction})
    initial = env.dirt.mask.copy()
    expert = ScriptedExpert(env, np.random.default_rng([seed, 0x57495045]))
    still = 0
    while True:
        step = expert.act(info)
        if step is None:
            raise RuntimeError(f"seed {seed}: the expert finished without inspecting")
        action, phase = step
        prev = info["attractor_pose"][:3].copy()
        _, _, _, _, info = env.step(action)
        far = env.pad_frame()[0][0] < env.config.scene.board_center[0] - env.config.scene.board_half
        still = still + 1 if phase == Phase.P4 and far and np.allclose(prev, action[:3]) else 0
        if still >= 3:
            return initial


def _visibility_row(seed: int, fractions: tuple[float, ...], image_size: int, threshold: int) -> dict:
    from tract_core.sim.inspection import read_ink

    env = WipeEnv(EnvConfig(image_size=image_size))
    try:
        initial = _at_first_inspection(env, seed)
        rng = np.random.default_rng([seed, 2])
        rows, cols = np.nonzero(initial)
        out = {}
        for frac in fractions:
            # a clustered residue: the initial marker nearest to a random point of it (a missed patch)
            i = rng.integers(len(rows))
            near = np.argsort((rows - rows[i]) ** 2 + (cols - cols[i]) ** 2)[: round(frac * len(rows))]
            residue = np.zeros_like(initial)
            residue[rows[near], cols[near]] = True
            env.dirt.keep(residue)
            dirty = {n: env.render_camera(n) for n in env.config.cameras}
            ink = read_ink(dirty["overhead"], env.config.scene).area_cm2
            env.dirt.keep(np.zeros_like(initial))
            clean = {n: env.render_camera(n) for n in env.config.cameras}
            changed = {
                n: int((np.abs(dirty[n].astype(int) - clean[n].astype(int)).max(-1) > threshold).sum())
                for n in dirty
            }
            out[str(frac)] = {"pixels": changed, "ink_cm2": ink}
        return out
    finally:
        env.close()


def visibility_table(
    seeds: list[int],
    fractions: tuple[float, ...] = (0.03, 0.05, 0.10, 0.20),
    image_size: int = 64,
    threshold: int = 10,
    workers: int = 1,
) -> dict:
    """Per view and residual fraction: pixels whose RGB changes by > ``threshold`` when the residue
    is erased, at the expert's first inspection pose, and what the expert's ink reading saw."""
    job = partial(_visibility_row, fractions=fractions, image_size=image_size, threshold=threshold)
    rows = map_seeds(job, seeds, workers, "visibility")
    table = {}
    for frac in fractions:
        per = [r[str(frac)] for r in rows]
        table[f"{round(100 * frac)}%"] = {
            **{n: spread((p["pixels"][n] for p in per), 0) for n in per[0]["pixels"]},
            "overhead_ink_cm2": spread((p["ink_cm2"] for p in per), 2),
        }
    return {"image_size": image_size, "threshold": threshold, "seeds": [seeds[0], seeds[-1]], "table": table}


# ---------------------------------------------------------------------- friction preconditions
MODES = ("open_loop", "constant_lead", "integrator")
STALL_S = 1.0  # a pad held for this long while its attractor moves is a stalled stroke [s]


def _demo(seed: int) -> dict:
    ep = run_expert_episode(seed, "nominal", render=False)
    return {"seed": seed, "action": ep.action, "state": ep.state, "phase": ep.phase}


def _replay(job: tuple[dict, str, str], integrator: dict, horizon: int = 30) -> dict:
    """Replay one nominal demonstration's commands at ``friction`` in ``mode``; P3 statistics."""
    demo, friction, mode = job
    cfg = IntegratorConfig.from_dict(integrator)
    g_p = cfg.phases[Phase.P3].g_p
    env = WipeEnv(EnvConfig(render=False))
    try:
        _, info = env.reset(seed=demo["seed"], options={"friction": friction})
        actions, phases = demo["action"].astype(float), demo["phase"]
        integ = ResponseDeficitIntegrator(cfg)
        real_prev, real_now = None, pose_from_pos_wxyz(info["ee_pose"])
        ack, q = None, 0
        pad_path = att_path = stuck = run = longest = 0.0
        pad_prev = att_prev = None
        s_max = 0.0
        for t, a in enumerate(actions):
            q += t > 0 and phases[t] != phases[t - 1]
            ctx = Context(int(phases[t]), q, 0)
            cmd = a
            if mode == "constant_lead" and phases[t] == Phase.P3 and t > 0:
                step = a[:3] - actions[t - 1, :3]
                n = float(np.linalg.norm(step))
                cmd = a.copy()
                if n > 1e-5:
                    cmd[:3] += g_p * step / n
            elif mode == "integrator":
                raw = actions[np.minimum(np.arange(t, t + horizon), len(actions) - 1)]
                out = integ.step(
                    tick=t,
                    context=ctx,
                    te_action=a,
                    real_prev=real_prev,
                    real_now=real_now,
                    raw_chunk=RawChunk(raw, t, ctx),
                    ack=ack,
                )
                cmd, s_max = out.command, max(s_max, out.s)
            _, _, terminated, truncated, info = env.step(cmd)
            clamps = info["clamps"]
            ack = Ack(ctx, t, t + 1, not info["diverged"] and not any(clamps.values()))
            real_prev, real_now = real_now, pose_from_pos_wxyz(info["ee_pose"])
            if phases[t] == Phase.P3:
                pad, att = env.pad_frame()[0][:2], info["attractor_pose"][:2]
                if pad_prev is not None:
                    dp, da = float(np.linalg.norm(pad - pad_prev)), float(np.linalg.norm(att - att_prev))
                    pad_path, att_path = pad_path + dp, att_path + da
                    held = (dp * env.config.tick_hz < STUCK_SPEED) and (da * env.config.tick_hz > STUCK_SPEED)
                    stuck, run = stuck + held, (run + 1) * held
                    longest = max(longest, run)
                pad_prev, att_prev = pad, att
            else:
                pad_prev = att_prev = None
            if terminated or truncated:
                break
        return {
            "ratio": pad_path / max(att_path, 1e-9),
            "stuck_s": stuck / env.config.tick_hz,
            "stalled": longest / env.config.tick_hz >= STALL_S,
            "dirt_left": info["dirt_remaining"],
            "s_max": s_max,
        }
    finally:
        env.close()


def precondition_table(
    seeds: list[int], frictions: tuple[str, ...] = ("nominal", "perturbed", "top"), workers: int = 1
) -> dict:
    """Can friction suppress the demonstrated motion, and can the integrator give it back?

    The integrator is fitted on the same nominal demonstrations (σ, θ, active phases, g_p), as the
    trainer fits it after the freeze; ``constant_lead`` adds that g_p along the commanded motion in
    every P3 tick, i.e. the integrator's full correction applied blindly.
    """
    demos = map_seeds(_demo, seeds, workers, "demos")
    fit = fit_integrator_params(
        np.concatenate([d["action"] for d in demos]),
        np.concatenate([d["state"] for d in demos]),
        np.concatenate([d["phase"] for d in demos]),
        np.concatenate([np.full(len(d["phase"]), i) for i, d in enumerate(demos)]),
    )
    integrator = fit.config.to_dict()
    jobs = [(d, f, m) for f in frictions for m in MODES for d in demos]
    rows = map_seeds(partial(_replay, integrator=integrator), jobs, workers, "replays")
    table = {}
    for f in frictions:
        for m in MODES:
            g = [r for r, (_, jf, jm) in zip(rows, jobs, strict=True) if (jf, jm) == (f, m)]
            table[f"{f}/{m}"] = {
                "pad_over_attractor_path": spread((r["ratio"] for r in g), 3),
                "stuck_s": spread((r["stuck_s"] for r in g), 2),
                "dirt_left_pct": spread((100 * r["dirt_left"] for r in g), 1),
                "stalled": sum(r["stalled"] for r in g),
                "s_max": spread((r["s_max"] for r in g), 2),
            }
    p3 = integrator["phases"][Phase.P3]
    return {
        "seeds": [seeds[0], seeds[-1]],
        "integrator_P3": {"g_p": p3["g_p"], "active": p3["active"]},
        "active_phases": [i for i, p in enumerate(integrator["phases"]) if p["active"]],
        "table": table,
    }
