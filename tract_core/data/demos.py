"""`tract demos`: scripted-expert demonstrations, written as a LeRobot v3.0 dataset.

Episode i runs the expert with seed ``seed + i`` in the ``--scene`` (fixed or randomized holder
pose). Worker processes (spawn context, or Ray tasks with ``--backend ray``) generate episodes in
parallel and return them; only the parent writes them, in episode order, one committed transaction
each, so the dataset is the same for any ``--workers`` or backend and an interrupted run keeps
every finished episode. An existing dataset at ``--out`` is appended to (if it holds the same
benchmark), but never with a seed it already holds: such a run is refused, and ``--resume`` runs
only the seeds of the range still missing (the rerun of an interrupted run). At the end the files
are consolidated.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Iterable, Iterator
from functools import partial
from pathlib import Path

from tract_core import backend
from tract_core.backend import Backend, in_order, track
from tract_core.data.episode import Episode
from tract_core.data.lerobot import LeRobotDataset, LeRobotWriter, is_dataset, rework_count
from tract_core.errors import UsageError
from tract_core.world import parse_scene


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("data/default"),
        help="dataset directory, created or appended to (default data/default)",
    )
    parser.add_argument("--episodes", type=int, default=50, help="number of episodes to add (default 50)")
    parser.add_argument("--seed", type=int, default=0, help="episode i uses seed SEED + i (default 0)")
    backend.add_arguments(parser, "episodes")
    parser.add_argument("--friction", choices=("nominal", "perturbed"), default="nominal")
    parser.add_argument("--scene", default="fixed", help="holder pose: fixed or randomized (default fixed)")
    parser.add_argument(
        "--image-size", type=int, default=64, help="policy camera side in pixels (default 64)"
    )
    parser.add_argument(
        "--resume", action="store_true", help="skip the seeds of the range that --out already holds"
    )


def _check(args: argparse.Namespace) -> None:
    if args.episodes < 1:
        raise UsageError(f"--episodes must be at least 1, got {args.episodes}")
    if args.seed < 0:
        raise UsageError(f"--seed must be non-negative, got {args.seed}")
    if args.image_size < 16:
        raise UsageError(f"--image-size must be at least 16 pixels, got {args.image_size}")
    parse_scene(args.scene)


def _seeds(args: argparse.Namespace) -> list[int]:
    """The seeds to run: SEED..SEED+EPISODES-1, less those ``--out`` holds with ``--resume``;
    without it a seed already there is a UsageError (a rerun would duplicate episodes)."""
    wanted = range(args.seed, args.seed + args.episodes)
    held = set(LeRobotDataset(args.out).episodes["seed"].drop_nulls()) if is_dataset(args.out) else set()
    again = [s for s in wanted if s in held]
    if again and not args.resume:
        raise UsageError(
            f"{args.out} already holds seeds {_spans(again)} of {_spans(wanted)}; "
            "pass --resume to run only the missing ones, or choose another --seed"
        )
    return [s for s in wanted if s not in held]


def _spans(seeds: Iterable[int]) -> str:
    """``0..3, 7, 9..10``: consecutive seeds as ranges."""
    spans: list[list[int]] = []
    for s in seeds:
        if spans and s == spans[-1][1] + 1:
            spans[-1][1] = s
        else:
            spans.append([s, s])
    return ", ".join(str(a) if a == b else f"{a}..{b}" for a, b in spans)


def _episodes(
    seeds: list[int], friction: str, scene: str, image_size: int, where: Backend
) -> Iterator[Episode]:
    """Expert episodes in seed order, generated on ``where``."""
    from tract_core.sim.expert import run_expert_episode

    job = partial(run_expert_episode, friction=friction, image_size=image_size, scene=scene)
    yield from in_order(track(where.run(job, seeds), len(seeds), "demos", "ep"))


def run(args: argparse.Namespace) -> int:
    _check(args)
    where = backend.from_args(args)
    seeds = _seeds(args)
    if not seeds:
        print(f"demos: {args.out} already holds seeds {_spans(range(args.seed, args.seed + args.episodes))}")
        return 0
    writer = LeRobotWriter(args.out)
    t0 = time.perf_counter()
    metas, frames, reworks = [], 0, 0
    episodes = _episodes(seeds, args.friction, args.scene, args.image_size, where)
    for ep in episodes:
        writer.append(ep)
        metas.append(ep.meta)
        frames += len(ep)
        reworks += rework_count(ep.phase) > 0
    writer.consolidate()
    successes = sum(bool(m.get("success")) for m in metas)
    completions = [m["wipe_completion"] for m in metas if m.get("wipe_completion") is not None]
    median = f"{statistics.median(completions):.2f}%" if completions else "n/a"
    print(
        f"demos: {len(metas)} episodes (seeds {_spans(seeds)}, {args.friction}, {args.scene} scene)"
        f" -> {args.out}\n"
        f"  success {successes}/{len(metas)} ({100 * successes / len(metas):.1f}%), "
        f"median wipe completion {median}, {reworks} with re-wipe (P4->P2), "
        f"{frames} frames, {time.perf_counter() - t0:.1f} s"
    )
    return 0
