import json

import numpy as np
import pytest

from tract_core.sim.env import EnvConfig, WipeEnv
from tract_core.sim.expert import ScriptedExpert, run_expert_episode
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
    assert m["n_ticks"] == len(episode) and 300 < len(episode) < 1500  # 10-50 s of sim time
    assert m["source"] == "scripted" and m["seed"] == 1 and m["friction"]["condition"] == "nominal"
    assert m["rework_count"] == int(np.sum((episode.phase[:-1] == 4) & (episode.phase[1:] == 2)))
    json.dumps(m)


def test_episode_layout(episode):
    T = len(episode)
    assert episode.state.shape == (T, STATE_DIM) and episode.action.shape == (T, ACTION_DIM)
    assert set(episode.images) == {"external", "wrist"}
    assert episode.images["wrist"].shape == (T, 32, 32, 3)
    # frame t pairs the observation at tick t with the action of tick t: the TCP follows the attractor
    lag = np.linalg.norm(episode.state[1:, :3] - episode.action[:-1, :3], axis=1)
    assert np.median(lag) < 0.02
    # the gripper closes for the carry and opens at the end
    assert episode.action[:, 6].max() == 1.0 and episode.action[-1, 6] == 0.0


def test_oracle_follows_the_expert():
    env = WipeEnv(EnvConfig(render=False))
    _, info = env.reset(seed=2)
    expert = ScriptedExpert(env, np.random.default_rng(2))
    labels, oracle = [], []
    while (step := expert.act(info)) is not None:
        labels.append(int(step[1]))
        _, _, _, _, info = env.step(step[0])
        oracle.append(info["oracle_phase"])
    env.close()
    assert WIPING_GRAPH.is_legal_sequence(oracle) and WIPING_GRAPH.is_legal_sequence(labels)
    # same phase visits (incl. any P4 -> P2 rework); framewise agreement up to boundary lags (the
    # oracle sees P4 -> P5 only once the tool leaves the board area, ~1 s after the expert heads off)
    runs = lambda seq: [p for i, p in enumerate(seq) if i == 0 or seq[i - 1] != p]  # noqa: E731
    assert runs(oracle) == runs(labels)
    assert np.mean(np.array(labels) == np.array(oracle)) > 0.8
    assert info["tool_returned"]


@pytest.mark.slow
@pytest.mark.parametrize("friction", ["nominal", "perturbed"])
def test_expert_over_seeds(friction):
    metas = [run_expert_episode(s, friction, image_size=32).meta for s in range(10)]
    assert not any(m["diverged"] for m in metas)
    if friction == "nominal":
        assert sum(m["success"] for m in metas) >= 9
        assert np.median([m["wipe_completion"] for m in metas]) >= 97.0
    assert any(m["rework_count"] > 0 for m in metas)
