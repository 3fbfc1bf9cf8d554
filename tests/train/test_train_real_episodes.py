import pytest
from conftest import assert_every_term_decreases, read_metrics, run_cli, train_argv


@pytest.fixture(scope="module")
def expert_dataset(tmp_path_factory):
    """Two full scripted-expert demonstrations (16-px views) written as a LeRobot dataset."""
    from tract_core.data.lerobot import LeRobotWriter
    from tract_core.sim.expert import run_expert_episode

    root = tmp_path_factory.mktemp("expert") / "data"
    writer = LeRobotWriter(root)
    for seed in (1, 2):
        writer.append(run_expert_episode(seed, image_size=16))
    return root


@pytest.mark.slow
@pytest.mark.parametrize("arch", ["act", "act_phase", "flat", "tract"])
def test_expert_demonstrations_train_every_term_down(expert_dataset, tiny_configs, tmp_path, arch):
    assert run_cli(train_argv(expert_dataset, arch, tmp_path / arch, tiny_configs)) == 0
    assert_every_term_decreases(read_metrics(tmp_path / arch), arch)
