"""RunRecorder writes an .rrd whose γ, phase and s_t series read back unchanged with rerun's reader."""

from __future__ import annotations

import numpy as np
import pytest

from tract_core.rerun_log import RecorderConfig, RunRecorder, default_blueprint, default_path, read_series
from tract_core.telemetry import TickRecord

H = 30


def _records(n: int) -> list[TickRecord]:
    """A run whose accepted phase lags the raw proposal, with a moving route boundary and deficit."""
    rng = np.random.default_rng(0)
    out = []
    accepted = 0
    for t in range(n):
        raw = min(t // 10, 5)
        transition = raw > accepted and t % 10 == 3
        if transition:
            accepted += 1
        k = int(np.clip(H - t % H, 0, H))
        pi = np.zeros(H + 1)
        pi[k] = 1.0
        out.append(
            TickRecord(
                tick=t,
                time_s=t / 30,
                episode=0,
                variant="TF",
                transition_seq=accepted,
                epoch=accepted,
                raw_phase=raw,
                accepted_phase=accepted,
                p_adv=float(rng.uniform()),
                transition=transition,
                gamma=np.cumsum(pi)[:H],
                k_t=k,
                s=float(np.sin(t / 7) ** 2),
                rho=float(rng.uniform()),
                e_tilde=float(rng.uniform()),
                correction=np.zeros(6),
                policy_action=rng.normal(size=7),
                command=rng.normal(size=7),
                ee_pose=np.array([0.5, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0]),
                attractor_pose=np.array([0.5, 0.0, 0.29, 0.0, 1.0, 0.0, 0.0]),
                dirt_remaining=1.0 - t / n,
                pad_mu=None if t < 5 else (0.75 if 10 <= t < 20 else 0.3),  # lifted, then a spot
                clamps={"workspace": t == 5},
                events=["stall suspected"] if t == 7 else [],
                images={"external": rng.integers(0, 255, (32, 32, 3), dtype=np.uint8)},
            )
        )
    return out


def test_series_read_back(tmp_path):
    records = _records(45)
    path = default_path(tmp_path, "TF", 3)
    assert path.name.endswith("_TF_3.rrd")
    with RunRecorder(path, RecorderConfig(horizon=H)) as recorder:
        for rec in records:
            recorder.log(rec, board=rec.images["external"] if recorder.board_due(rec.tick) else None)
        recorder.event("run ended: test")

    gamma = read_series(path, "route/gamma")
    assert gamma["tick"].to_list() == [r.tick for r in records]
    np.testing.assert_allclose(np.array(gamma["scalars"].to_list()), np.stack([r.gamma for r in records]))

    accepted = read_series(path, "phase/accepted")
    raw = read_series(path, "phase/raw")
    assert accepted["scalars"].list.first().to_list() == [r.accepted_phase for r in records]
    assert raw["scalars"].list.first().to_list() == [r.raw_phase for r in records]

    mu = read_series(path, "friction/pad_mu")  # no row while the pad touches nothing
    assert mu["tick"].to_list() == [r.tick for r in records if r.pad_mu is not None]
    assert mu["scalars"].list.first().to_list() == [r.pad_mu for r in records if r.pad_mu is not None]

    s = read_series(path, "integrator/s")
    np.testing.assert_allclose(s["scalars"].list.first().to_numpy(), [r.s for r in records])
    np.testing.assert_allclose(
        s["sim_time"].dt.total_nanoseconds().to_numpy() / 1e9, [r.time_s for r in records]
    )

    def text(category: str) -> list[str]:
        return read_series(path, f"events/{category}")["text"].explode().to_list()

    transitions = read_series(path, "events/transition")
    assert transitions["tick"].to_list() == [r.tick for r in records if r.transition]
    assert text("transition")[0] == "transition P0 -> P1 (q=1)"
    assert len(text("lineage")) == len(transitions)
    assert text("clamp") == ["clamp active: workspace"]
    assert text("loop") == ["stall suspected"]
    assert text("run") == ["run ended: test"]
    assert len(read_series(path, "board")) == 3  # ticks 0, 15, 30

    with pytest.raises(KeyError):
        read_series(path, "no/such/entity")


def test_default_path_never_overwrites(tmp_path):
    first = default_path(tmp_path, "A0", 1)
    first.write_bytes(b"")
    assert default_path(tmp_path, "A0", 1) != first


def test_the_blueprint_gives_each_quantity_its_own_axis():
    """Wipe completion (0-1) and contact force (0-20 N) on one axis would flatten the completion."""

    def views(container):
        for item in getattr(container, "contents", []):
            yield from views(item)
        if hasattr(container, "origin"):
            yield container

    series = [
        v
        for v in views(default_blueprint(RecorderConfig()).root_container)
        if type(v).__name__ == "TimeSeriesView"
    ]
    origins = [str(v.origin) for v in series]
    assert "/wipe" in origins and "/contact" in origins
    assert all(str(v.contents) == "$origin/**" for v in series)  # none gathers entities from elsewhere
