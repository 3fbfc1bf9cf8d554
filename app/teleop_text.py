"""What the teleop panel shows as text: the status lines and the dataset's episode table."""

from __future__ import annotations

from app.session import State, Status
from app.teleop import NAMES, EpisodeRow
from tract_core.task_graph import PHASE_DESCRIPTIONS
from tract_core.teleop import RecState, TeleopStatus


def describe(phase: int | None) -> str:
    return "–" if phase is None else f"{NAMES[phase]} ({PHASE_DESCRIPTIONS[phase]})"


def rate_label(rate: float) -> str:
    return f"{rate:g}x"


def status_markdown(st: TeleopStatus | None, active: bool, owner: int | None, sim: Status) -> str:
    """The panel's status text (also what the browser test reads)."""
    who = "nobody (any tab can take control)" if owner is None else f"viser client {owner}"
    lines = [f"**teleop {'on' if active else 'off'}** · driven by {who}"]
    if st is None:
        return lines[0]
    if active:
        pace = "" if sim.state is State.PAUSED else f" at {rate_label(sim.rate)}"
        lines.append(f"sim **{sim.state}**{pace} · t = {sim.sim_time:.1f} s")
    if st.recording is RecState.RECORDING:
        lines.append(f"● **recording** · {st.frames} frames ({st.frames / 30:.1f} s) · seed {st.seed}")
        lines.append(f"label **{describe(st.label)}**")
        hint = " → *Take suggestion* would apply it" if st.suggestion_legal else ""
        lines.append(f"oracle suggests {describe(st.oracle)}{hint}")
    elif st.recording is RecState.STOPPED:
        phases = " ".join(NAMES[p] for p in st.phase_sequence)
        lines.append(f"**episode ready**: {st.frames} frames · {phases} · save, discard or re-record")
    else:
        lines.append(f"recorder {st.recording}")
    if active:
        on = [k for k, v in st.clamps.items() if v]
        gripper = "closed" if st.gripper > 0.5 else "open"
        lock = "locked pad-down" if st.locked else "free"
        lines.append(f"clamps: {', '.join(on) or 'none'} · gripper {gripper} · orientation {lock}")
    return "  \n".join(lines)


def episodes_markdown(rows: list[EpisodeRow] | None, dataset: str) -> str:
    """The Episodes folder's table (None: no dataset there yet)."""
    if rows is None:
        return f"no dataset at `{dataset}` yet: *Save* creates it"
    lines = ["| # | source | frames | phases | success |", "|---|---|---|---|---|"]
    for r in rows:
        phases = " ".join(str(p) for p in r.phase_sequence)
        lines.append(f"| {r.index} | {r.source} | {r.length} | {phases} | {'yes' if r.success else 'no'} |")
    return "\n".join(lines)
