import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from tract_core.manager import PhaseManagerConfig
from tract_core.task_graph import WIPING_GRAPH
from tract_core.train.calibrate import CalibrationGrid, EpisodeEvidence, calibrate, replay, score

P = WIPING_GRAPH.num_phases
SMALL = CalibrationGrid(
    advance_threshold=(0.5, 0.8),
    advance_debounce=(1, 2, 4),
    rework_threshold=(0.5,),
    rework_debounce=(1, 3),
    require_raw_agreement=(False, True),
)


def _labels(rework: bool) -> np.ndarray:
    runs = [(0, 30), (1, 20), (2, 25), (3, 60), (4, 15)] + ([(2, 10), (3, 30), (4, 15)] if rework else [])
    return np.concatenate([np.full(n, p) for p, n in [*runs, (5, 40)]])


def _ideal_evidence(labels: np.ndarray, spikes: list[int] = ()) -> EpisodeEvidence:
    """Heads that know the truth: p_adv(c_prev) = 1 iff the label is n(c_prev); plus false spikes."""
    T = len(labels)
    succ = np.array([WIPING_GRAPH.successor_or_self(c) for c in range(P)])
    p_adv = (labels[:, None] == succ[None, :]).astype(float) * 0.95 + 0.02
    p_adv[:, P - 1] = 0.02
    e_rw = np.full((T, P), 0.02)
    e_rw[labels == 2, 4] = 0.95
    for t in spikes:
        p_adv[t, :] = 0.9  # one-tick false advance evidence whatever the held phase
    return EpisodeEvidence(labels=labels, raw=labels.copy(), p_adv=p_adv, e_rw=e_rw)


def test_replay_feeds_back_the_accepted_phase():
    labels = _labels(rework=False)
    ev = _ideal_evidence(labels)
    acc, illegal = replay(ev, WIPING_GRAPH, PhaseManagerConfig(advance_threshold=0.5, advance_debounce=3))
    assert illegal == 0
    # every boundary is accepted debounce-1 = 2 ticks late, never early
    b = np.flatnonzero(np.diff(labels)) + 1
    np.testing.assert_array_equal(np.flatnonzero(np.diff(acc)) + 1, b + 2)


def test_calibration_rejects_a_debounce_that_spikes_break():
    ev = [_ideal_evidence(_labels(r), spikes=[10, 100, 170]) for r in (False, True)]
    # with debounce 1 the spike at tick 10 advances P0 -> P1 early and the chain runs ahead
    naive = score(ev, WIPING_GRAPH, PhaseManagerConfig(advance_threshold=0.5, advance_debounce=1))
    res = calibrate(ev, WIPING_GRAPH, SMALL)
    assert res.score.feasible and res.score.illegal == 0
    assert res.config.advance_debounce >= 2
    assert res.score.accuracy > naive.accuracy
    assert res.score.exact_chains == 2  # the rework episode's P4 -> P2 -> ... chain is reproduced
    assert res.config.mode == "chronological"


def test_infeasible_evidence_still_prefers_complete_chains():
    labels = _labels(rework=False)
    ev = _ideal_evidence(labels)
    ev.p_adv[:, 3] = 0.55  # P3 -> P4 evidence is weak: only a low threshold completes the chain
    res = calibrate([ev], WIPING_GRAPH, SMALL)
    assert res.score.complete == 1 and res.config.advance_threshold == 0.5


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_calibrated_manager_never_replays_an_illegal_transition(seed):
    rng = np.random.default_rng(seed)
    evs = []
    for _ in range(2):
        T = int(rng.integers(20, 120))
        labels = np.sort(rng.integers(0, P, T))
        evs.append(
            EpisodeEvidence(
                labels=labels,
                raw=rng.integers(0, P, T),
                p_adv=rng.random((T, P)),
                e_rw=rng.random((T, P)),
            )
        )
    res = calibrate(evs, WIPING_GRAPH, SMALL)
    assert res.score.illegal == 0
    for ev in evs:
        acc, illegal = replay(ev, WIPING_GRAPH, res.config)
        assert illegal == 0 and WIPING_GRAPH.is_legal_sequence([WIPING_GRAPH.initial, *map(int, acc)])
