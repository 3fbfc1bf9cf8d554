import numpy as np
import pytest
from synthetic_episodes import synthetic_episode, wiping_phases

from tract_core.sim.inspection import visible_ink_cm2
from tract_core.sim.scene import SceneConfig
from tract_core.train.stats import NormStats, compute_stats
from tract_core.train.timegrid import to_deployment_grid
from tract_core.train.windows import WindowConfig, WindowDataset, holds_end_pose
from tract_core.world import CAMERAS

H, K = 30, 10


def _unit_stats() -> NormStats:
    return NormStats(np.zeros(13), np.ones(13), np.zeros(7), np.ones(7))


def _dataset(phases, fps=30.0, **window) -> WindowDataset:
    ep = to_deployment_grid(synthetic_episode(phases, fps=fps), fps)
    return WindowDataset([ep], _unit_stats(), WindowConfig(horizon=H, history=K, **window))


def _sample(ds: WindowDataset, t0: int, seq_len: int = 1, lag: int = 0) -> dict:
    b = ds.batch(np.array([[0, t0]]), seq_len, np.array([lag]))
    return {k: v[0].numpy() for k, v in b.items()}


def test_k_star_crossing_none_terminal_and_rework_excluded():
    ds = _dataset(wiping_phases(rework=True))
    ph = ds.episodes[0].phase
    b01 = 20  # first P1 tick
    assert _sample(ds, b01 - 12)["k_star"][0] == 12
    assert _sample(ds, b01)["k_star"][0] == 15  # c_t = P1 now; P2 starts 15 ticks later
    t_wipe = int(np.argmax(ph == 3))
    assert _sample(ds, t_wipe)["k_star"][0] == H  # 40 ticks of P3: no boundary inside 30 queries
    t_p5 = int(np.argmax(ph == 5))
    assert _sample(ds, t_p5)["k_star"][0] == H  # terminal
    t_rw = int(np.flatnonzero((ph[:-1] == 4) & (ph[1:] == 2))[0]) + 1  # first P2 after P4
    # a P4 chunk that re-wipes (P4 -> P2) has no boundary: n(P4) = P5 lies behind the rework
    assert _sample(ds, t_rw - 5)["k_star"][0] == H


def test_k_star_is_the_first_successor_query():
    ds = _dataset(wiping_phases())
    ph = ds.episodes[0].phase
    for t in range(len(ph)):
        s = _sample(ds, t)
        succ = {0: 1, 1: 2, 2: 3, 3: 4, 4: 5}.get(int(ph[t]))
        hits = [j for j in range(H) if t + j < len(ph) and succ is not None and ph[t + j] == succ]
        assert s["k_star"][0] == (hits[0] if hits else H)


def test_padding_and_route_labels_past_the_end():
    ds = _dataset(wiping_phases())
    T = len(ds.episodes[0].phase)
    s = _sample(ds, T - 5)
    assert not s["action_pad"][0, :5].any() and s["action_pad"][0, 5:].all()
    assert (s["route_labels"][0, 5:] == -1).all() and (s["route_labels"][0, :5] == 5).all()
    # padded actions repeat the last frame (masked out by the loss)
    np.testing.assert_array_equal(s["actions"][0, 5:], np.repeat(s["actions"][0, 4:5], H - 5, axis=0))


def test_future_actions_are_the_expert_chunk():
    ds = _dataset(wiping_phases())
    a = ds.episodes[0].action
    s = _sample(ds, 40, seq_len=3)
    for i in range(3):
        np.testing.assert_array_equal(s["actions"][i], a[40 + i : 40 + i + H])


def test_exec_history_is_strictly_past():
    ds = _dataset(wiping_phases())
    a = ds.episodes[0].action
    T = len(a)
    for t in range(T):
        s = _sample(ds, t)
        hist, mask = s["exec_hist"][0], s["exec_mask"][0]
        assert mask.sum() == min(t, K)
        np.testing.assert_array_equal(hist[mask], a[max(0, t - K) : t])  # oldest first, ends at a_{t-1}
        # every command in the synthetic episode is distinct: a_t (or anything later) must not leak in
        assert not any(np.array_equal(h, a[u]) for h in hist[mask] for u in range(t, T))


def test_episode_prefix_is_causal():
    ds = _dataset(wiping_phases())
    e = ds.episodes[0]
    s = _sample(ds, 50, seq_len=4)
    assert s["ep_len"] == 54
    pre = s["ep_lowdim"]
    np.testing.assert_array_equal(pre[:, :13], e.state[:54])
    np.testing.assert_array_equal(pre[0, 13:], np.zeros(7))
    np.testing.assert_array_equal(pre[1:, 13:], e.action[:53])  # (s_τ, a_{τ-1}); a_53 is absent


def test_advance_and_rework_targets_follow_the_lagged_accepted_phase():
    ds = _dataset(wiping_phases(rework=True))
    ph = ds.episodes[0].phase
    b = 20  # P0 -> P1 at tick 20
    s = _sample(ds, b - 2, seq_len=8, lag=1)
    # lagged: the Manager still holds the previous segment's phase (P0) all through the P1 segment
    np.testing.assert_array_equal(s["prev_phase"], np.zeros(8))
    np.testing.assert_array_equal(s["advance"], [0, 0, 1, 1, 1, 1, 1, 1])
    assert not s["rework"].any()
    unlagged = _sample(ds, b - 2, seq_len=8, lag=0)
    np.testing.assert_array_equal(unlagged["prev_phase"], ph[np.arange(b - 3, b + 5)])
    np.testing.assert_array_equal(unlagged["advance"], [0, 0, 1, 0, 0, 0, 0, 0])
    t_rw = int(np.flatnonzero((ph[:-1] == 4) & (ph[1:] == 2))[0]) + 1
    r = _sample(ds, t_rw, seq_len=4, lag=1)
    np.testing.assert_array_equal(r["prev_phase"], [4, 4, 4, 4])
    # the transport back to the board with the Manager still in P4 is no rework evidence by default
    # (it would teach the head the motion, not the dirt); rework_on_lag makes it positive
    np.testing.assert_array_equal(r["rework"], [0, 0, 0, 0])
    assert not r["advance"].any()  # P2 is not n(P4)
    assert _sample(ds, t_rw, seq_len=4, lag=0)["rework"].tolist() == [0, 0, 0, 0]
    assert _sample(ds, t_rw - 1, seq_len=1, lag=0)["rework"].tolist() == [1]  # the inspection's last tick
    on_lag = _dataset(wiping_phases(rework=True), rework_on_lag=True)
    np.testing.assert_array_equal(_sample(on_lag, t_rw, seq_len=4, lag=1)["rework"], [1, 1, 1, 1])
    assert _sample(on_lag, t_rw, seq_len=4, lag=0)["rework"].tolist() == [1, 0, 0, 0]
    assert _sample(ds, 0, lag=1)["prev_phase"][0] == ph[0]  # c_{-1} = c_0 at the start


def test_batch_shapes_and_dtypes():
    ds = _dataset(wiping_phases())
    b = ds.batch(ds.anchors(5)[[0, 7, 90]], 5, np.array([0, 1, 2]))
    assert b["images"].shape == (3, 5, len(CAMERAS), 3, 16, 16) and str(b["images"].dtype) == "torch.uint8"
    assert b["exec_hist"].shape == (3, 5, K, 7) and b["exec_mask"].shape == (3, 5, K)
    assert b["actions"].shape == (3, 5, H, 7) and b["route_labels"].shape == (3, 5, H)
    assert b["ep_lowdim"].shape == (3, 95, 20) and b["ep_len"].tolist() == [5, 12, 95]


def test_60hz_episode_gives_the_30hz_windows():
    # the same phase timing recorded at 60 Hz (twice the frames) and at 30 Hz
    ds60 = _dataset(wiping_phases(scale=2), fps=60.0)
    ds30 = _dataset(wiping_phases(scale=1), fps=30.0)
    e60, e30 = ds60.episodes[0], ds30.episodes[0]
    np.testing.assert_array_equal(e60.phase, e30.phase)
    np.testing.assert_array_equal(e60.k_star, e30.k_star)
    np.testing.assert_array_equal(e60.route, e30.route)
    # the chunk of tick 10 holds the attractor at t = (10 + j) / 30 s of the source clock
    x = _sample(ds60, 10)["actions"][0, :, 0]
    np.testing.assert_allclose(x, 0.4 + 0.1 * (10 + np.arange(H)) / 30, atol=1e-6)


def test_stats_normalise_and_floor_constant_channels():
    eps = [synthetic_episode(wiping_phases(), seed=s) for s in range(2)]
    st = compute_stats(np.concatenate([e.state for e in eps]), np.concatenate([e.action for e in eps]))
    z = st.norm_action(np.concatenate([e.action for e in eps]))
    assert abs(z[:, 0].mean()) < 1e-5 and abs(z[:, 0].std() - 1) < 1e-4
    assert st.action_std[2] == pytest.approx(1e-3)  # z is constant: floored at 1 mm
    assert st.action_std[3] == pytest.approx(1e-2)  # no roll: floored at 0.01 rad


def test_windows_refuse_a_missing_camera():
    ep = synthetic_episode(wiping_phases())
    del ep.images["wrist"]
    with pytest.raises(ValueError, match="wrist"):
        WindowDataset([ep], _unit_stats())


def test_the_inspection_that_ends_in_a_rework_is_rework_evidence():
    ds = _dataset(wiping_phases(rework=True))
    ph = ds.episodes[0].phase
    t_rw = int(np.flatnonzero((ph[:-1] == 4) & (ph[1:] == 2))[0]) + 1
    first_p4 = int(np.flatnonzero(ph == 4)[0])
    assert first_p4 < t_rw - 4
    # the Manager holds P4 through the inspection that sends the tool back to P2: all positive
    inspect = _sample(ds, t_rw - 4, seq_len=4, lag=0)
    np.testing.assert_array_equal(inspect["prev_phase"], [4, 4, 4, 4])
    np.testing.assert_array_equal(inspect["rework"], [1, 1, 1, 1])
    # the last P4 segment ends in P5, not in a rework: no rework evidence there
    last_p4 = int(np.flatnonzero(ph == 4)[-1])
    assert ph[last_p4 + 1] == 5
    assert not _sample(ds, last_p4 - 3, seq_len=4, lag=0)["rework"].any()
    # the lagged Manager still in P3 at the first P4 tick: P3 has no rework edge
    assert not _sample(ds, first_p4, seq_len=2, lag=1)["rework"].any()


def test_the_ink_target_is_the_visible_ink_of_each_overhead_frame():
    """ink_t = log(1 + visible ink [cm²]) of tick t's overhead frame; NaN when the view is not used."""
    ep = to_deployment_grid(synthetic_episode(wiping_phases()), 30.0)
    ep.images["overhead"][5, 6:10, 6:10] = 0  # a black spot on one frame reads as ink
    ds = WindowDataset([ep], _unit_stats(), WindowConfig(horizon=H, history=K))
    want = np.log1p(visible_ink_cm2(ep.images["overhead"][3:8], SceneConfig()))
    np.testing.assert_allclose(_sample(ds, 3, seq_len=5)["ink"], want, rtol=1e-6)
    assert _sample(ds, 5)["ink"][0] > _sample(ds, 4)["ink"][0]
    no_view = WindowDataset([ep], _unit_stats(), WindowConfig(horizon=H, history=K, cameras=("external",)))
    assert np.isnan(_sample(no_view, 3)["ink"]).all()


def test_holds_end_pose_is_the_hand_within_tol_of_its_segments_last_position():
    phase = np.array([0, 0, 0, 4, 4, 4, 4])
    pos = np.zeros((7, 3))
    pos[:, 0] = [0.0, 0.02, 0.1, 0.3, 0.295, 0.2, 0.3]
    np.testing.assert_array_equal(holds_end_pose(phase, pos, 0.01), [0, 0, 1, 1, 1, 0, 1])


def test_pose_labels_mark_only_the_inspection_pose_of_a_re_wiped_segment():
    """rework_label "pose": of the P4 segment a re-wipe follows, only the ticks at its end pose are
    positives; "segment" marks every tick of it."""
    phases = wiping_phases(rework=True)
    segment, pose = _dataset(phases), _dataset(phases, rework_label="pose")
    a = pose.episodes[0]
    ph, ticks = a.phase, np.arange(len(a.phase))
    prev = pose.lagged_prev(0, ticks, 0)
    seg = segment.rework_target(0, ticks, prev)
    at = pose.rework_target(0, ticks, prev)
    np.testing.assert_array_equal(at, seg & a.at_end_pose)
    t_rw = int(np.flatnonzero((ph[:-1] == 4) & (ph[1:] == 2))[0]) + 1
    assert seg[t_rw - 9 : t_rw].all() and at[t_rw - 1] and at.sum() < seg.sum()  # P4 from its 2nd tick
    with pytest.raises(ValueError, match="rework_label"):
        WindowConfig(rework_label="dirt")
