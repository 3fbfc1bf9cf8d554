"""What ends the first P3 early: the measurements of docs/results.md, "What ends the first P3 early".

Run from the repository root with the project's interpreter, ``S`` being this file
(docs/results/v4s/randomized_demos/early_advance/early_advance.py):

    python S swap CKPT SCENE SEED...
    python S lift CKPT SCENE SEED T0 T1
    python S hold CKPT SCENE FRICTION SEED...
    python S nocross CKPT SCENE FRICTION PHASE SEED...
    python S rework CKPT SCENE FRICTION THRESHOLD DEBOUNCE SEED...
    python S inspect CKPT SCENE SEED...
    python S demos DATA
    python S figure PNG LIFT_TXT...

CKPT is a tract checkpoint directory (``tract_core/checkpoints/tract`` or a ``tract train --out``).
``swap``, ``hold`` and ``nocross`` wrap the policy's frozen tick graphs (``TractPolicy._graphs``) to read
or change what the Manager and the generator are given; nothing is written to the checkpoint.
"""

from __future__ import annotations

import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import polars as pl
import torch

from tract_core.eval.checkpoints import LoadedPolicy, load_policy
from tract_core.eval.protocol import EvalConfig, TrialSpec
from tract_core.eval.runner import TrialWorker
from tract_core.policy.inference import _Decode
from tract_core.runtime import ControlLoop

P3, P4 = 3, 4
LAG = 30  # ticks: the reference is 1 s before the advance, when p_adv is ~0
FORCE = slice(9, 12)  # f_x, f_y, f_z in the 13-D state (tract_core.spaces.STATE_NAMES)
STATE_GROUPS = {"pos": slice(0, 6), "vel": slice(6, 9), "force": FORCE}
CONTACT_N = 3.0  # the dirt's contact threshold


def _worker(loaded: LoadedPolicy) -> TrialWorker:
    """The evaluation's own trial worker (the protocol's environment and time limit, run_trial),
    serving ``loaded`` as it is, wrapped graphs included; its boards go to a scratch folder."""
    out = Path(tempfile.mkdtemp(prefix="early_advance-"))
    return TrialWorker(EvalConfig(record=False), loaded.path.parent, out, loader=lambda _: loaded)


def _loop(loaded: LoadedPolicy) -> ControlLoop:
    return loaded.loop(_worker(loaded).env(loaded), "TF")


def _episode(loop: ControlLoop, seed: int, scene: str, friction: str = "nominal") -> list:
    loop.reset(seed=seed, friction=friction, scene=scene)
    records = []
    while not loop.done:
        records.append(loop.tick())
    return records


def _advance_tick(records: list) -> int | None:
    """The first tick of the p_adv > 0.5 run that ends the first P3 (None: P3 never ends)."""
    phases = [r.accepted_phase for r in records]
    exit_ = next((i for i in range(1, len(phases)) if (phases[i - 1], phases[i]) == (P3, P4)), None)
    if exit_ is None:
        return None
    t = exit_
    while t > 0 and records[t - 1].accepted_phase == P3 and (records[t - 1].p_adv or 0.0) > 0.5:
        t -= 1
    return t


def swap(ckpt: Path, scene: str, seeds: list[int]) -> None:
    """p_adv at the advance tick with one input group taken from LAG ticks earlier, and the converse.

    Groups: the Manager's own inputs (its state and a^exec, h_ep, its views, the whole M_t) and the
    inputs of the frozen generator encoder that M_t is made from (views, state by group, h_exec).
    """
    loaded = load_policy(ckpt)
    graphs = loaded.policy._graphs
    encode, evidence = graphs.encode, graphs.evidence
    enc_in: list[tuple] = []
    ev_in: list[tuple] = []

    def seen_encode(*args):
        enc_in.append(tuple(a.clone() for a in args))
        return encode(*args)

    def seen_evidence(*args):
        ev_in.append(tuple(a.clone() for a in args))
        return evidence(*args)

    graphs.encode, graphs.evidence = seen_encode, seen_evidence
    loop = _loop(loaded)

    def p_adv(memory, x, h, prev, images) -> float:
        return float(evidence(memory, x, h, prev, images)[1][-2])

    def part_from(args: tuple, other: tuple, index: int, part: slice | None = None) -> tuple:
        """``args`` with input ``index`` (or its state entries ``part``) taken from ``other``."""
        out = list(args)
        if part is None:
            out[index] = other[index]
        else:
            out[index] = args[index].clone()
            out[index][0, part] = other[index][0, part]
        return tuple(out)

    def swaps(enc: tuple, ev: tuple, o_enc: tuple, o_ev: tuple) -> dict[str, float]:
        """p_adv of (enc, ev) with one group from (o_enc, o_ev); ev = (M_t, x, h_ep, c_prev, views)."""
        row = {f"manager state {g}": p_adv(*part_from(ev, o_ev, 1, s)) for g, s in STATE_GROUPS.items()}
        row["manager a_exec"] = p_adv(*part_from(ev, o_ev, 1, slice(13, 20)))
        row["manager h_ep"] = p_adv(*part_from(ev, o_ev, 2))
        row["manager views"] = p_adv(*part_from(ev, o_ev, 4))
        row["M_t (whole)"] = p_adv(*part_from(ev, o_ev, 0))
        row["encoder views"] = p_adv(encode(*part_from(enc, o_enc, 0)), *ev[1:])
        row["encoder state"] = p_adv(encode(*part_from(enc, o_enc, 1)), *ev[1:])
        for g, s in STATE_GROUPS.items():
            row[f"encoder state {g}"] = p_adv(encode(*part_from(enc, o_enc, 1, s)), *ev[1:])
        row["encoder h_exec"] = p_adv(encode(*part_from(enc, o_enc, 2)), *ev[1:])
        return row

    for seed in seeds:
        enc_in.clear()
        ev_in.clear()
        records = _episode(loop, seed, scene)
        t = _advance_tick(records)
        if t is None or t < LAG:
            print(seed, "the first P3 does not end")
            continue
        adv, ref = (enc_in[t], ev_in[t]), (enc_in[t - LAG], ev_in[t - LAG])
        necessity, sufficiency = swaps(*adv, *ref), swaps(*ref, *adv)
        r, r0 = records[t], records[t - LAG]
        print(
            f"seed {seed}: advance at tick {t}, dirt {r.dirt_remaining:.2f}, "
            f"force {r.contact_force or 0:.1f} N "
            f"(tick {t - LAG}: {r0.contact_force or 0:.1f} N); p_adv {p_adv(*adv[1]):.2f} "
            f"(tick {t - LAG}: {p_adv(*ref[1]):.2f})"
        )
        head = "p_adv at the advance, group from 1 s before | 1 s before, group from the advance"
        print(f"  {'group':22s} {head}")
        for name in necessity:
            print(f"  {name:22s} {necessity[name]:.2f} | {sufficiency[name]:.2f}", flush=True)


def lift(ckpt: Path, scene: str, seed: int, t0: int, t1: int) -> None:
    """Per tick before the advance: phase, p_adv, contact force, hand z, the fused command's attractor z,
    and the newest chunk's γ_0 and boundary k_t = argmax π (Eq. 6)."""
    loop = _loop(load_policy(ckpt))
    records = _episode(loop, seed, scene)
    print("tick phase p_adv force_N hand_z_m policy_z_m gamma0 k_t")
    for r in records[t0 : t1 + 1]:
        gamma0 = "-" if r.gamma is None else f"{r.gamma[0]:.2f}"
        print(
            f"{r.tick} {r.accepted_phase} {r.p_adv or 0:.2f} {r.contact_force or 0:.1f} "
            f"{r.ee_pose[2]:.4f} {r.policy_action[2]:.4f} {gamma0} {r.k_t}"
        )


def hold(ckpt: Path, scene: str, friction: str, seeds: list[int], force: np.ndarray) -> None:
    """Closed-loop trials where, while the pad presses (|f| > 3 N), the Manager (M_t and its own state)
    sees ``force`` instead of the measured force; the generator decodes from the real M_t."""
    loaded = load_policy(ckpt)
    policy = loaded.policy
    graphs = policy._graphs
    encode, evidence = graphs.encode, graphs.evidence
    mean = torch.from_numpy(policy._state_mean[FORCE])
    std = torch.from_numpy(policy._state_std[FORCE])
    held = (torch.from_numpy(force) - mean) / std
    manager_memory = None

    def held_force(state):
        if float((state[0, FORCE] * std + mean).norm()) <= CONTACT_N:
            return state
        state = state.clone()
        state[0, FORCE] = held
        return state

    def two_encodes(images, state, hist, mask):
        nonlocal manager_memory
        manager_memory = encode(images, held_force(state), hist, mask)
        return encode(images, state, hist, mask)

    def held_evidence(memory, x, h, prev, images):
        return evidence(manager_memory, held_force(x), h, prev, images)

    graphs.encode, graphs.evidence = two_encodes, held_evidence
    _trials(loaded, scene, friction, seeds)


def nocross(ckpt: Path, scene: str, friction: str, phase: int, seeds: list[int]) -> None:
    """Closed-loop trials where a chunk decoded for accepted phase ``phase`` is that phase's head
    alone: γ = 0 in Eqs. 7-8, so no step crosses into the next phase before the Manager accepts it
    (π is still predicted; the γ reported is the 0 executed). Chunks of the other phases are routed
    as usual by the frozen graph. The P3 chunk is the runtime's own eager decode
    (policy.inference._Decode) over a generator held to the oracle gate γ = 0."""
    loaded = load_policy(ckpt)
    model = loaded.policy.model
    generator = model.generator
    no_route = torch.zeros(1, model.cfg.horizon)
    routed_forward = generator.forward
    generator.forward = lambda memory, p, oracle_gamma=None, gate_mix=1.0: routed_forward(
        memory, p, no_route, 0.0
    )
    current_only = _Decode(model)
    decode = loaded.policy._graphs.decode

    def current_head(memory, accepted):
        return current_only(memory, accepted) if int(accepted) == phase else decode(memory, accepted)

    loaded.policy._graphs.decode = current_head
    _trials(loaded, scene, friction, seeds)


def rework(ckpt: Path, scene: str, friction: str, threshold: float, debounce: int, seeds: list[int]) -> None:
    """Closed-loop trials with the checkpoint's Manager but another rework threshold and debounce."""
    loaded = load_policy(ckpt)
    manager = replace(loaded.manager, rework_threshold=threshold, rework_debounce=debounce)
    _trials(replace(loaded, manager=manager), scene, friction, seeds)


def _trials(loaded: LoadedPolicy, scene: str, friction: str, seeds: list[int]) -> None:
    worker = _worker(loaded)
    wins = 0
    for seed in seeds:
        row = worker.run(TrialSpec("TF", friction, seed, scene)).row
        wins += row["success"]
        dirt = f"dirt {row['final_dirt']:.3f}"
        phases = "".join(str(p) for p in row["phase_sequence"])
        print(seed, row["success"], row["failure_reason"], dirt, row["ticks"], phases, flush=True)
    print(f"{wins}/{len(seeds)}")


def inspect(ckpt: Path, scene: str, seeds: list[int]) -> None:
    """Dirt left when P4 starts, and e_rw over P4 (its peak and longest run above 0.5)."""
    loop = _loop(load_policy(ckpt))
    for seed in seeds:
        records = _episode(loop, seed, scene)
        p4 = [r for r in records if r.accepted_phase == P4]
        if not p4:
            print(seed, "no P4")
            continue
        e = np.array([r.e_rw or 0.0 for r in p4])
        run = best = 0
        for v in e:
            run = run + 1 if v > 0.5 else 0
            best = max(best, run)
        print(
            f"seed {seed}: P4 from tick {p4[0].tick}, dirt {p4[0].dirt_remaining:.2f}; "
            f"e_rw peak {e.max():.2f}, "
            f"{best} ticks in a row > 0.5; re-wipes {sum(r.rework for r in records)}"
        )


def _frames(data: Path) -> pl.DataFrame:
    """Every frame of a LeRobot v3.0 dataset's parquet files."""
    return pl.concat([pl.read_parquet(p) for p in sorted((data / "data").rglob("*.parquet"))])


def demo_force(data: Path) -> np.ndarray:
    """Mean force over the demonstrations' P3 ticks with the pad pressing (|f| > 3 N)."""
    frames = _frames(data)
    state = np.stack(frames["observation.state"].to_numpy())
    pressing = (frames["phase"].to_numpy() == P3) & (np.linalg.norm(state[:, FORCE], axis=1) > CONTACT_N)
    return state[pressing, FORCE].mean(0).astype(np.float32)


def demos(data: Path) -> None:
    """At each P3 -> P4 label: the force, and whether the attractor has begun to rise."""
    frames = _frames(data)
    forces, raised = [], 0
    for _, ep in frames.group_by("episode_index", maintain_order=True):
        phase = ep["phase"].to_numpy()
        action = np.stack(ep["action"].to_numpy())
        state = np.stack(ep["observation.state"].to_numpy())
        for i in np.flatnonzero((phase[:-1] == P3) & (phase[1:] == P4)) + 1:
            pressing_z = action[i - 60 : i - 30, 2].mean()
            raised += bool((action[i - 30 : i + 1, 2] - pressing_z > 0.002).any())
            forces.append(np.linalg.norm(state[i, FORCE]))
    f = np.array(forces)
    print(
        f"{len(f)} P3 -> P4 labels: |f| there median {np.median(f):.1f} N "
        f"(min {f.min():.1f}, max {f.max():.1f}); "
        f"attractor > 2 mm above its pressing level in the last 30 ticks of P3: {raised}"
    )
    print("mean pressing force in P3 [N]:", demo_force(data).round(2))


def figure(png: Path, traces: list[Path]) -> None:
    """One column per ``lift`` output: hand and command z, contact force, k_t, p_adv, against tick."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.2 * len(traces), 7.5), layout="constrained")
    axes = fig.subplots(4, len(traces), sharex="col", squeeze=False)
    for col, path in enumerate(traces):
        t = pl.read_csv(path, separator=" ")
        tick = t["tick"].to_numpy()
        ax = axes[:, col]
        ax[0].plot(tick, 1e3 * t["hand_z_m"].to_numpy(), label="hand z")
        ax[0].plot(tick, 1e3 * t["policy_z_m"].to_numpy(), label="command z (fused chunk)")
        ax[1].plot(tick, t["force_N"].to_numpy(), color="C2")
        ax[2].step(tick, t["k_t"].to_numpy(), where="post", color="C4")
        ax[3].plot(tick, t["p_adv"].to_numpy(), color="C3", label="p_adv")
        ax[3].step(tick, t["phase"].to_numpy() == P4, where="post", color="k", lw=0.8, label="P4 accepted")
        ax[0].set_title(path.stem.removeprefix("lift_"), fontsize=9)
        for a, name in zip(ax, ("z [mm]", "contact force [N]", "newest chunk's k_t", "p_adv"), strict=True):
            a.set_ylabel(name)
            a.grid(alpha=0.3)
        ax[-1].set_xlabel("tick (30 Hz)")
        if col == 0:
            ax[0].legend(fontsize=7)
            ax[3].legend(fontsize=7)
    fig.savefig(png, dpi=110)


def main(argv: list[str]) -> None:
    cmd, args = argv[0], argv[1:]
    if cmd == "swap":
        swap(Path(args[0]), args[1], [int(s) for s in args[2:]])
    elif cmd == "lift":
        lift(Path(args[0]), args[1], *(int(a) for a in args[2:5]))
    elif cmd == "hold":
        force = demo_force(Path("data/randomized"))
        hold(Path(args[0]), args[1], args[2], [int(s) for s in args[3:]], force)
    elif cmd == "nocross":
        nocross(Path(args[0]), args[1], args[2], int(args[3]), [int(s) for s in args[4:]])
    elif cmd == "rework":
        rework(Path(args[0]), args[1], args[2], float(args[3]), int(args[4]), [int(s) for s in args[5:]])
    elif cmd == "inspect":
        inspect(Path(args[0]), args[1], [int(s) for s in args[2:]])
    elif cmd == "demos":
        demos(Path(args[0]))
    elif cmd == "figure":
        figure(Path(args[0]), [Path(a) for a in args[1:]])
    else:
        raise SystemExit(
            f"unknown command {cmd!r} (swap, lift, hold, nocross, rework, inspect, demos, figure)"
        )


if __name__ == "__main__":
    main(sys.argv[1:])
