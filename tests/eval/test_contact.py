import numpy as np
import pytest

from tract_core.cli import main
from tract_core.eval.contact import trial_contact
from tract_core.task_graph import Phase
from tract_core.telemetry import TickRecord

HZ, K = 30.0, 1000.0


def _tick(
    t: int, ee_x: float, att_x: float, mu: float, force: float = 20.0, phase: int = Phase.P3
) -> TickRecord:
    pose = lambda x: np.r_[x, 0.1, 0.05, 1.0, 0.0, 0.0, 0.0]  # noqa: E731
    return TickRecord(
        tick=t,
        time_s=t / HZ,
        episode=0,
        variant="TR",
        ee_pose=pose(ee_x),
        attractor_pose=pose(att_x),
        oracle_phase=phase,
        contact_force=force,
        pad_mu=mu,
    )


def test_a_pad_held_on_a_spot_while_its_attractor_moves_on():
    """20 ticks at 3 cm/s with a 1.5 cm lead on a μ 0.45 board (dead band 0.9 cm at 20 N), then 6
    ticks held on a μ 1.0 spot (2 cm) while the attractor moves on, then sliding again."""
    recs, ee, att = [], 0.5, 0.515
    for t in range(40):
        on = 20 <= t < 26
        if not on:
            ee += 0.001
        att += 0.001
        recs.append(_tick(t, ee, att, 1.0 if on else 0.45))
    recs.append(_tick(40, ee, att, None, force=0.0, phase=Phase.P4))  # lifted: not a wiping tick
    out = trial_contact(recs, board_mu=0.45, k_pos=K, tick_hz=HZ)
    assert out["wiping_s"] == pytest.approx(40 / HZ, abs=0.01)
    spot, bare = out["on_spot"], out["off_spot"]
    assert spot["s"] == pytest.approx(6 / HZ, abs=0.01) and spot["mu"][0] == 1.0
    assert spot["dead_band_cm"][0] == pytest.approx(2.0) and bare["dead_band_cm"][0] == pytest.approx(0.9)
    assert bare["lead_cm"][0] == pytest.approx(1.5, abs=0.2) and bare["lead_over_band"] > 0.9
    assert spot["stuck"] == 1.0 and bare["stuck"] == 0.0
    (run,) = out["stuck_runs"]
    assert run["on_spot"] and run["s"] == pytest.approx(6 / HZ, abs=1e-3)
    # the lead grows by the attractor's 1 mm per tick while the pad is held: 1.5 -> 2.1 cm
    assert run["lead_cm"] == pytest.approx([1.5, 2.1], abs=0.01)
    assert run["dead_band_cm"] == pytest.approx(2.0)
    # the attractor keeps its 3 cm/s whether the pad slides or is held
    assert run["target_speed_cm_s"] == pytest.approx(3.0) and bare["target_speed_sliding_cm_s"][
        0
    ] == pytest.approx(3.0)
    assert spot["target_speed_sliding_cm_s"] == []  # never slid on the spot


def test_a_gap_between_wiping_ticks_is_not_a_stuck_pad():
    """Ticks 0-9 and 20-29 wipe, with a lift-off between them: the pad comes down where it left
    the board and its attractor 2 cm further on. Across the gap nothing was held."""
    first = [_tick(t, 0.5 + 0.001 * t, 0.515 + 0.001 * t, 0.45) for t in range(10)]
    second = [_tick(t, 0.509 + 0.001 * (t - 20), 0.544 + 0.001 * (t - 20), 0.45) for t in range(20, 30)]
    recs = first + second
    out = trial_contact(recs, board_mu=0.45, k_pos=K, tick_hz=HZ)
    assert out["stuck_runs"] == [] and out["on_spot"] == {} and out["off_spot"]["stuck"] == 0.0


def test_no_wiping_ticks():
    out = trial_contact([_tick(0, 0.5, 0.5, None, force=0.0, phase=Phase.P1)], 0.3, K, HZ)
    assert out == {"wiping_s": 0.0, "on_spot": {}, "off_spot": {}, "stuck_runs": []}


def test_bench_contact_refuses_an_unknown_variant(capsys):
    assert main(["bench", "contact", "--variant", "TX"]) == 2
    assert "unknown variant 'TX'" in capsys.readouterr().err


def test_bench_contact_refuses_a_spot_raise_out_of_range(capsys):
    assert main(["bench", "contact", "--spot-raise", "5"]) == 2
    assert "--spot-raise must be 0-1 mm" in capsys.readouterr().err
