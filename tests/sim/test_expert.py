import json
from dataclasses import replace
from itertools import pairwise

import numpy as np
import pytest

from tract_core.sim.env import BENCHMARK, CAMERAS, EnvConfig, WipeEnv
from tract_core.sim.expert import ExpertConfig, ScriptedExpert, run_expert_episode
from tract_core.sim.inspection import read_ink
from tract_core.spaces import ACTION_DIM, STATE_DIM
from tract_core.task_graph import WIPING_GRAPH, Phase


@pytest.fixture(scope="module")
def episode():
    return run_expert_episode(1, "nominal", image_size=32)


def test_expert_completes_a_legal_sequence(episode):
    m = episode.meta
    assert m["success"] and not m["diverged"]
    assert WIPING_GRAPH.is_legal_sequence(episode.phase.tolist())
    assert set(episode.phase.tolist()) == set(range(6)) and episode.phase[-1] == Phase.P5
    assert m["wipe_completion"] >= 95.0 and m["dirt_remaining"] <= 0.05
    # 15-50 s of sim time: a wipe, stepping back to inspect off the board, the return
    assert m["n_ticks"] == len(episode) and 450 < len(episode) < 1500
    assert m["source"] == "scripted" and m["seed"] == 1 and m["friction"]["condition"] == "nominal"
    assert m["scene"] == "fixed" and m["benchmark"] == BENCHMARK == "wipe-v4"
    xy, z, yaw = m["tool_rest_error"]
    assert xy < 0.015 and abs(z) < 0.005 and yaw < 0.15
    # the nominal board's sticky spot makes it push (extra lead), never past push_max
    assert 0.0 < m["push_max"] <= ExpertConfig().push_max
    assert m["rework_count"] == int(np.sum((episode.phase[:-1] == 4) & (episode.phase[1:] == 2)))
    json.dumps(m)


def test_episode_layout(episode):
    T = len(episode)
    assert episode.state.shape == (T, STATE_DIM) and episode.action.shape == (T, ACTION_DIM)
    assert set(episode.images) == set(CAMERAS) == {"external", "wrist", "overhead"}
    assert episode.images["wrist"].shape == (T, 32, 32, 3)
    # frame t pairs the observation at tick t with the action of tick t: the TCP follows the attractor
    # in free space; in P3 the attractor leads the pad along the stroke and presses below the board
    gap = episode.state[1:, :3] - episode.action[:-1, :3]
    p3 = episode.phase[:-1] == Phase.P3
    assert np.median(np.linalg.norm(gap[~p3], axis=1)) < 0.015
    c = ExpertConfig()
    lead = np.median(np.linalg.norm(gap[p3, :2], axis=1))
    assert c.lead[0] - 0.004 < lead < c.lead[1] + c.push_max
    assert c.press_depth[0] < np.median(gap[p3, 2]) < 0.03  # TCP above its attractor: pressing
    # the gripper closes for the carry and opens at the end
    assert episode.action[:, 6].max() == 1.0 and episode.action[-1, 6] == 0.0


@pytest.fixture(scope="module")
def planning_env():
    """A reset fixed-scene env and the full dirt region [x_lo, y_lo, x_hi, y_hi] the first pass plans."""
    env = WipeEnv(EnvConfig(render=False))
    env.reset(seed=0)
    h, (bx, by) = env.config.dirt.region_half, env.config.scene.board_center
    yield env, np.array([bx - h, by - h, bx + h, by + h])
    env.close()


def test_stroke_plan_is_one_routine(planning_env):
    """Every episode plans the full region the same way: three columns from the near (-x) side, 5 cm
    apart (at most 2·pad_half_x·(1 - column_overlap)), starting at the y end nearer the holder and
    alternating; only the column jitter and the overshoot differ between episodes."""
    env, region = planning_env
    c, sc = ExpertConfig(), env.config.scene
    by = sc.board_center[1]
    plans = [np.array(ScriptedExpert(env, np.random.default_rng(s)).plan(region)) for s in range(8)]
    holder_y = env.holder_pose[0][1]
    for pts in plans:
        assert pts.shape == (6, 2)
        gaps, widest = np.diff(pts[::2, 0]), 2 * sc.pad_half[0] * (1 - c.column_overlap)
        assert np.all(gaps > 0) and np.all(gaps <= widest + 2 * c.column_jitter)
        assert np.allclose(pts[::2, 0], pts[1::2, 0])  # each stroke runs along y
        near = np.argmin(np.abs(pts[:2, 1] - holder_y))
        assert near == 0 and holder_y < by  # the first stroke leaves from the holder's side
        assert np.all(np.sign(pts[1::2, 1] - pts[::2, 1]) == [1, -1, 1])  # boustrophedon
    spread = np.ptp(np.stack(plans), axis=0)
    assert np.all(spread[:, 0] <= 2 * c.column_jitter) and np.all(spread[:, 1] <= c.overshoot[1] + 1e-9)


def test_edge_margin_moves_the_outer_columns_out_and_keeps_the_overlap(planning_env):
    env, region = planning_env
    wider = ExpertConfig(column_jitter=0.0)  # v4's 2 cm margin
    plain = replace(wider, edge_margin=0.0)  # v3's
    plain_pts, margin_pts = (
        np.array(ScriptedExpert(env, np.random.default_rng(0), c).plan(region)) for c in (plain, wider)
    )
    px, (x_lo, x_hi) = env.config.scene.pad_half[0], region[[0, 2]]
    assert wider.edge_margin == 0.02
    np.testing.assert_allclose(plain_pts[::2, 0][[0, -1]] + [-px, px], [x_lo, x_hi])
    np.testing.assert_allclose(margin_pts[::2, 0][[0, -1]] + [-px, px], [x_lo - 0.02, x_hi + 0.02])
    assert len(margin_pts) == len(plain_pts) == 6
    assert np.diff(margin_pts[::2, 0]).max() <= 2 * px * (1 - wider.column_overlap) + 1e-9


REWORK_SEED = 2  # re-wipes once at nominal friction (inspections read 2.82, then 0.00 cm²)


@pytest.fixture(scope="module")
def rework_run() -> dict:
    """``run_expert_episode(REWORK_SEED, render=False)``'s loop, recording per tick the expert's label,
    the oracle's phase and privileged facts, and at each inspection what the board truly holds."""
    env = WipeEnv(EnvConfig(render=False))
    try:
        _, info = env.reset(seed=REWORK_SEED)
        expert = ScriptedExpert(env, np.random.default_rng([REWORK_SEED, 0x57495045]))
        sc, dirt = env.config.scene, env.dirt
        rest = env.holder_pose[0][:2]
        run = {"label": [], "oracle": [], "pad": [], "grasped": [], "truth_cm2": [], "clean_cm2": []}
        while (step := expert.act(info)) is not None:
            if len(expert.inspections) > len(run["truth_cm2"]):  # it has just read the overhead view
                run["truth_cm2"].append(float(dirt.mask.sum() * dirt.pitch**2 * 1e4))
                mask = dirt.mask.copy()  # what the same view shows of an erased board: the arm and tool
                dirt.keep(np.zeros_like(mask))
                run["clean_cm2"].append(read_ink(env.render_camera("overhead"), sc).area_cm2)
                dirt.keep(mask)  # restored exactly: the episode goes on unchanged
            run["label"].append(int(step[1]))
            _, _, _, _, info = env.step(step[0])
            run["oracle"].append(info["oracle_phase"])
            run["pad"].append(env.pad_frame()[0])
            run["grasped"].append(info["grasped"])
        run.update(
            expert=expert,
            info=info,
            board=(np.array(sc.board_center), sc.board_half),
            rest=rest,
            near_holder=env.config.oracle.near_holder,
        )
        return run
    finally:
        env.close()


def _runs(seq):
    return [p for i, p in enumerate(seq) if i == 0 or seq[i - 1] != p]


def test_oracle_follows_the_expert(rework_run):
    labels, oracle = rework_run["label"], rework_run["oracle"]
    assert WIPING_GRAPH.is_legal_sequence(oracle) and WIPING_GRAPH.is_legal_sequence(labels)
    # same phase visits, incl. the P4 -> P2 re-wipe; framewise agreement up to boundary lags (the
    # oracle sees P4 -> P5 only once the tool is within near_holder of its slot, ~1 s after the
    # expert heads off from the inspection pose)
    assert _runs(oracle) == _runs(labels)
    assert _runs(oracle).count(Phase.P2) == 2
    assert np.mean(np.array(labels) == np.array(oracle)) > 0.8
    assert rework_run["info"]["tool_returned"]


def test_oracle_p5_starts_near_the_holder(rework_run):
    """v2's P4 -> P5 edge: the grasped tool within near_holder of its slot, not "off the board" (the
    inspection pose is off the board, and the oracle must stay in P4 there)."""
    oracle = np.array(rework_run["oracle"])
    pad = np.array(rework_run["pad"])
    grasped = np.array(rework_run["grasped"])
    centre, half = rework_run["board"]
    to_holder = np.linalg.norm(pad[:, :2] - rework_run["rest"], axis=1)
    off_board = np.any(np.abs(pad[:, :2] - centre) >= half + 0.02, axis=1)
    inspecting = (oracle == Phase.P4) & off_board & grasped
    assert inspecting.sum() > 15  # over half a second at each inspection pose, still P4
    t5 = int(np.argmax(oracle == Phase.P5))
    assert oracle[t5 - 1] == Phase.P4 and grasped[t5]
    near = rework_run["near_holder"]
    assert to_holder[t5] < near <= to_holder[t5 - 1]
    assert np.all(to_holder[oracle == Phase.P4] >= near)


def test_expert_rewipes_what_the_overhead_view_shows(rework_run):
    """The expert's inspection reads the overhead policy view: ink at or above rework_ink_cm2 sends it
    back (P4 -> P2) over the inked box; it stops once the view is (nearly) clean."""
    expert, labels = rework_run["expert"], np.array(rework_run["label"])
    c = expert.config
    seen = [r.area_cm2 for r in expert.inspections]
    truth, clean = rework_run["truth_cm2"], rework_run["clean_cm2"]
    reworks = int(np.sum((labels[:-1] == Phase.P4) & (labels[1:] == Phase.P2)))
    assert expert.rework_count == reworks >= 1
    assert len(seen) == expert.rework_count + 1
    assert all(a >= c.rework_ink_cm2 for a in seen[:-1])  # each re-wipe followed visible ink
    assert seen[-1] < c.rework_ink_cm2 or expert.rework_count == c.max_rework
    assert all(b < a for a, b in pairwise(seen))  # each re-wipe removed ink
    # from the inspection pose the arm and the tool are out of the view: what it reads is the marker
    assert max(clean) < 0.1
    for s, t in zip(seen, truth, strict=True):
        assert s == pytest.approx(t, rel=0.2, abs=0.2)
    # the re-wipe's strokes go over the box the first inspection saw, not the whole dirt region
    box = expert.inspections[0].box
    p = np.array(rework_run["pad"])[: len(labels)]
    p3 = np.flatnonzero(labels == Phase.P3)
    second = p3[p3 > np.flatnonzero((labels[:-1] == Phase.P4) & (labels[1:] == Phase.P2))[0]]
    # (pad centres: within the box's +5 mm, plus at most 2 cm of stroke around a narrow box's middle,
    # column jitter and the waypoint tolerance)
    assert np.all(p[second, :2] >= box[:2] - 0.035) and np.all(p[second, :2] <= box[2:] + 0.035)


def test_expert_without_rewipe_saw_a_clean_board(episode):
    """Seed 1 (no re-wipe): its one inspection read less than the threshold."""
    m = episode.meta
    assert m["rework_count"] == 0 and len(m["inspection_ink_cm2"]) == 1
    assert m["inspection_ink_cm2"][0] < ExpertConfig().rework_ink_cm2


def _check_inspections(m: dict, c: ExpertConfig) -> None:
    """An episode's re-wipes follow its inspection readings (ExpertConfig.rework_ink_cm2, max_rework)."""
    seen, n = m["inspection_ink_cm2"], m["rework_count"]
    assert len(seen) == n + 1, m["seed"]
    assert all(a >= c.rework_ink_cm2 for a in seen[:-1]), m["seed"]
    assert seen[-1] < c.rework_ink_cm2 or n == c.max_rework, m["seed"]
    assert all(b < a for a, b in pairwise(seen)), m["seed"]


@pytest.mark.slow
@pytest.mark.parametrize("friction", ["nominal", "perturbed"])
def test_expert_over_seeds(friction):
    c = ExpertConfig()
    metas = [run_expert_episode(s, friction, render=False).meta for s in range(10)]
    assert not any(m["diverged"] for m in metas)
    assert sum(m["success"] for m in metas) >= 9
    assert np.median([m["wipe_completion"] for m in metas]) >= 97.0
    for m in metas:
        _check_inspections(m, c)
    rewiped = sum(m["rework_count"] > 0 for m in metas)
    assert 0 < rewiped < len(metas)  # the decision depends on what the inspection sees
