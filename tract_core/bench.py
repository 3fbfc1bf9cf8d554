"""`tract bench NAME`: benchmarks that print one JSON object.

``BENCHMARKS`` maps a name to ``(module, function, help)``; the function takes the parsed args and
returns a JSON-able dict. Modules are imported only when their benchmark runs, so a benchmark can
live next to the code it measures (``policy``, ``eval``, ``serve`` register here the same way).
"""

from __future__ import annotations

import argparse
import importlib
import json
import statistics
import time
from pathlib import Path

import numpy as np

from tract_core.errors import UsageError

BENCHMARKS: dict[str, tuple[str, str, str]] = {
    "sim": (
        "tract_core.bench",
        "bench_sim",
        "physics + control steps/s and real-time factor, without/with cameras",
    ),
    "policy": (
        "tract_core.policy.bench",
        "bench_policy",
        "tick latency p50/p99 and training samples/s per arch",
    ),
    "eval": ("tract_core.eval.bench", "bench_eval", "eval trials per hour, 6 variants, 2 workers"),
    "serve": ("app.bench", "bench_serve", "dashboard ticks/s, per-tick scene/plot/rerun cost, click latency"),
    "soak": ("app.soak", "bench_soak", "a real tract serve polled like the page for --minutes: RSS, errors"),
    "expert": ("tract_core.bench", "bench_expert", "scripted expert per friction and scene (docs/task.md)"),
    "holder": ("tract_core.bench", "bench_holder", "lead-in check: release 2 cm off, seated? (docs/task.md)"),
    "visibility": ("tract_core.bench", "bench_visibility", "residual-dirt pixels per view (docs/task.md)"),
    "friction": ("tract_core.bench", "bench_friction", "physics-only friction precondition table"),
    "contact": ("tract_core.bench", "bench_contact", "closed-loop lead against the dead band under the pad"),
    "reach": (
        "tract_core.bench",
        "bench_reach",
        "does the hand before the grasp follow the tool? (docs/results.md)",
    ),
}


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "name", choices=sorted(BENCHMARKS), help="; ".join(f"{k}: {v[2]}" for k, v in BENCHMARKS.items())
    )
    parser.add_argument("--repeats", type=int, default=3, help="timed repeats (median reported)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--friction", default="nominal", choices=("nominal", "perturbed"))
    parser.add_argument("--seeds", type=int, default=None, help="seeds SEED..SEED+N-1 (world checks)")
    parser.add_argument("--workers", type=int, default=1, help="processes (world checks)")
    parser.add_argument("--minutes", type=float, default=8.0, help="duration (soak)")
    parser.add_argument("--variant", default="TR", help="shipped variant, e.g. TR or TF (contact, reach)")
    parser.add_argument(
        "--checkpoints",
        type=Path,
        default=None,
        help="checkpoint root holding <arch>/ dirs (reach; default: shipped)",
    )
    parser.add_argument("--scene", default="randomized", help="fixed or randomized holder pose (reach)")
    parser.add_argument(
        "--spot-raise",
        type=float,
        default=0.0,
        metavar="MM",
        help="sticky spots this far above the board, 0-1 mm: a diagnostic world, not the protocol (contact)",
    )
    parser.add_argument(
        "--baseline",
        type=Path,
        help="checkpoint root whose T_F control tick is timed beside the shipped one (policy)",
    )
    parser.add_argument(
        "--baseline-views",
        type=lambda s: tuple(v for v in s.split(",") if v),
        metavar="CAMS",
        help="time beside it the shipped T_F restricted to these views, e.g. external,wrist (policy)",
    )


def run(args: argparse.Namespace) -> int:
    if args.repeats < 1:
        raise UsageError("--repeats must be >= 1")
    if args.workers < 1 or (args.seeds is not None and args.seeds < 1):
        raise UsageError("--workers and --seeds must be >= 1")
    if args.baseline is not None and args.baseline_views:
        raise UsageError("give --baseline or --baseline-views, not both")
    module, func, _ = BENCHMARKS[args.name]
    result = getattr(importlib.import_module(module), func)(args)
    print(json.dumps(result, indent=2))
    return 0


def bench_sim(args: argparse.Namespace) -> dict:
    """Replays one scripted episode's actions (reach, grasp, wipe in contact, return) in a fresh env,
    timing only ``env.step``: physics at 1 kHz + impedance control (+ 60 Hz rendering of both policy
    views), tick bookkeeping included."""
    from tract_core.sim.env import EnvConfig, WipeEnv
    from tract_core.sim.expert import run_expert_episode

    episode = run_expert_episode(args.seed, args.friction, image_size=args.image_size)
    out: dict = {
        "episode": {"seed": args.seed, "friction": args.friction, "ticks": len(episode)},
        "repeats": args.repeats,
    }
    for key, render in (("physics_control", False), ("with_cameras_60hz", True)):
        wall, cpu = [], []
        for _ in range(args.repeats):
            env = WipeEnv(EnvConfig(image_size=args.image_size, render=render))
            env.reset(seed=args.seed, options={"friction": args.friction})
            t_wall, t_cpu = 0.0, 0.0
            for action in episode.action:
                w0, c0 = time.perf_counter(), time.process_time()
                env.step(action.astype(np.float64))
                t_wall += time.perf_counter() - w0
                t_cpu += time.process_time() - c0
            dt = env.model.opt.timestep
            steps = round(env.data.time / dt)
            env.close()
            wall.append(steps / t_wall)
            cpu.append(steps / t_cpu)
        med = statistics.median(wall)
        out[key] = {
            "steps_per_s": round(med, 1),
            "real_time_factor": round(med * dt, 2),
            "all_steps_per_s": [round(r, 1) for r in wall],
            # process CPU time: what the sim costs when it has a core to itself (the machine is shared)
            "cpu_steps_per_s": round(statistics.median(cpu), 1),
            "cpu_real_time_factor": round(statistics.median(cpu) * dt, 2),
        }
    out["with_cameras_60hz"]["image_size"] = args.image_size
    return out


def _seeds(args: argparse.Namespace, default: int) -> list[int]:
    return list(range(args.seed, args.seed + (args.seeds or default)))


def bench_expert(args: argparse.Namespace) -> dict:
    """The scripted expert over 50 seeds, at both frictions, in the fixed and randomised scene."""
    from tract_core.sim.checks import expert_table
    from tract_core.sim.env import SCENES
    from tract_core.sim.friction import CONDITIONS

    return expert_table(_seeds(args, 50), list(CONDITIONS), list(SCENES), args.workers)


def bench_holder(args: argparse.Namespace) -> dict:
    """Release 2 cm off the slot in a random direction over 40 seeds: is the tool seated?"""
    from tract_core.sim.checks import holder_check

    return holder_check(_seeds(args, 40), 0.02, args.workers)


def bench_visibility(args: argparse.Namespace) -> dict:
    """Residual dirt of 3-20 % erased at the first inspection pose, 10 seeds."""
    from tract_core.sim.checks import visibility_table

    return visibility_table(_seeds(args, 10), image_size=args.image_size, workers=args.workers)


def bench_friction(args: argparse.Namespace) -> dict:
    """Nominal commands replayed open loop / constant lead / integrator at three frictions, 20 seeds."""
    from tract_core.sim.checks import precondition_table

    return precondition_table(_seeds(args, 20), workers=args.workers)


def bench_contact(args: argparse.Namespace) -> dict:
    """A shipped variant's wiping ticks over 6 seeds: μ under the pad, dead band, lead, stuck runs."""
    from tract_core.eval.contact import contact_table

    if not 0.0 <= args.spot_raise <= 1.0:
        raise UsageError(f"--spot-raise must be 0-1 mm, got {args.spot_raise}")
    seeds, raise_m = _seeds(args, 6), args.spot_raise / 1000
    return contact_table(args.variant, seeds, args.friction, workers=args.workers, spot_raise=raise_m)


def bench_reach(args: argparse.Namespace) -> dict:
    """The hand at 2 s against the tool, for a variant and for the expert, over 30 seeds."""
    from tract_core.eval.checkpoints import check_checkpoints, checkpoint_dir, default_checkpoint_root
    from tract_core.eval.reach import reach_table
    from tract_core.world import parse_scene

    root = args.checkpoints or default_checkpoint_root()
    check_checkpoints(root, [args.variant])
    scene = parse_scene(args.scene)
    return reach_table(
        checkpoint_dir(root, args.variant), args.variant, _seeds(args, 30), scene, workers=args.workers
    )
