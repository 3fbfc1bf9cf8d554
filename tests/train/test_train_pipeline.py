import json
import shutil
from itertools import pairwise
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import TINY_TRAIN, assert_every_term_decreases, read_metrics, run_cli, train_argv
from safetensors.numpy import load_file
from synthetic_episodes import synthetic_episode, wiping_phases

from tract_core.manager import PhaseManagerConfig
from tract_core.policy.checkpoint import load_checkpoint
from tract_core.task_graph import WIPING_GRAPH
from tract_core.train import pipeline
from tract_core.train.calibrate import replay
from tract_core.train.config import TrainConfig
from tract_core.train.windows import WindowDataset
from tract_core.world import BENCHMARK, CAMERAS, SCENES


@pytest.fixture(scope="module")
def runs(tiny_dataset, tiny_configs, tmp_path_factory):
    """One trained tiny checkpoint per arch (seed 0); tract's is the reference of the other tests."""
    root = tmp_path_factory.mktemp("runs")
    out = {}
    for arch in ("act", "act_phase", "flat", "tract"):
        out[arch] = root / arch
        assert run_cli(train_argv(tiny_dataset, arch, out[arch], tiny_configs)) == 0
    return out


def _weights(out):
    return load_file(str(out / "model.safetensors"))


@pytest.mark.parametrize("arch", ["act", "act_phase", "flat", "tract"])
def test_every_loss_term_decreases(runs, arch):
    assert_every_term_decreases(read_metrics(runs[arch]), arch)


def test_train_records_carry_the_step_clock(runs):
    records = read_metrics(runs["tract"])
    logs = [r for r in records if r["split"] == "train"]
    assert logs and all(0 <= r["data_s"] <= r["step_s"] and r["cpu_s"] >= 0 <= r["steal"] <= 1 for r in logs)
    assert not any({"step_s", "data_s", "cpu_s", "steal"} & set(r) for r in records if r["split"] == "eval")


def test_step_clock_averages_over_the_steps_since_the_last_lap(monkeypatch):
    now = {"wall": 100.0, "cpu": 10.0, "steal": 5.0, "idle": 50.0}
    monkeypatch.setattr(pipeline.time, "perf_counter", lambda: now["wall"])
    monkeypatch.setattr(pipeline.time, "process_time", lambda: now["cpu"])

    def host():
        return SimpleNamespace(
            _asdict=lambda: {"user": 40.0, "idle": now["idle"], "steal": now["steal"], "guest": 7.0}
        )

    monkeypatch.setattr(pipeline.psutil, "cpu_times", host)
    clock = pipeline.StepClock()
    now.update(wall=106.0, cpu=22.0, steal=8.0, idle=59.0)
    clock.data_seconds = 1.5
    assert clock.lap(3) == {"step_s": 2.0, "data_s": 0.5, "cpu_s": 4.0, "steal": 0.25}
    now.update(wall=107.0, cpu=23.0, idle=61.0)
    assert clock.lap(4) == {"step_s": 1.0, "data_s": 0.0, "cpu_s": 1.0, "steal": 0.0}


def test_outputs_and_fitted_parameters(runs, tiny_dataset):
    for arch, out in runs.items():
        assert (
            (out / "command.txt").read_text().startswith(f"tract train --data {tiny_dataset} --arch {arch}")
        )
        _, cfg, extra = load_checkpoint(out)
        assert cfg.arch == arch and cfg.norm is not None and cfg.safety_box is not None
        assert extra["command"] == (out / "command.txt").read_text().strip()
        assert ("manager" in extra) == (arch != "act")
        assert ("integrator" in extra) == ("integrator_fit" in extra) == (arch in ("flat", "tract"))
        assert extra["world"] == {"benchmark": BENCHMARK, "scenes": list(SCENES), "cameras": list(CAMERAS)}
        if arch != "act":
            PhaseManagerConfig.from_dict(extra["manager"])
            assert extra["calibration"]["score"]["illegal"] == 0


def test_gate_curriculum_goes_from_oracle_to_predicted(runs):
    logs = [r for r in read_metrics(runs["tract"]) if r["split"] == "train"]
    n0 = [r for r in logs if r["stage"] == "N0"]
    mix = [r["gate_mix"] for r in n0]
    assert mix[0] == 0.0 and mix[-1] == 1.0 and all(b >= a for a, b in pairwise(mix))
    assert all(r["gate_mix"] == 1.0 for r in logs if r["stage"] in ("N1", "N2", "N3"))


def test_nominal_frozen_while_manager_heads_are_fitted(runs):
    stages = runs["tract"] / "stages"
    before = load_file(str(stages / "N3" / "weights.safetensors"))
    after = load_file(str(stages / "manager" / "weights.safetensors"))
    manager_keys = {k for k in after if k.startswith("phase_heads.")}
    assert manager_keys
    for k, v in after.items():
        if k in manager_keys:
            continue
        np.testing.assert_array_equal(v, before[k], err_msg=k)
    assert any(not np.array_equal(after[k], before[k]) for k in manager_keys)
    # and the Manager heads were not touched by the nominal stages
    n0 = load_file(str(stages / "N0" / "weights.safetensors"))
    for k in manager_keys:
        np.testing.assert_array_equal(n0[k], before[k], err_msg=k)


def test_optimizers_never_mix_parameter_sets(runs):
    import torch

    model, _, _ = load_checkpoint(runs["tract"])
    for stage in ("N0", "manager"):
        opt = torch.optim.AdamW(pipeline.stage_parameters(model, stage))
        pipeline.check_optimizer(opt, model, stage)
    mixed = torch.optim.AdamW(model.nominal_parameters()[:2] + model.manager_parameters()[:1])
    for stage in ("N0", "manager"):
        with pytest.raises(RuntimeError, match="outside its own set"):
            pipeline.check_optimizer(mixed, model, stage)


def test_calibrated_manager_is_legal_on_the_replay(runs, tiny_dataset):
    from tract_core.train.loading import load_demonstrations

    model, _, extra = load_checkpoint(runs["tract"])
    run = json.loads((runs["tract"] / "run.json").read_text())
    cfg = TrainConfig.from_dict(run["train"])
    data, _ = load_demonstrations(tiny_dataset, cfg.window, progress=False)
    assert isinstance(data, WindowDataset)
    evidence = pipeline.collect_evidence(model, data, chunk=50, device=torch_cpu())
    manager = PhaseManagerConfig.from_dict(extra["manager"])
    for ev in evidence:
        acc, illegal = replay(ev, WIPING_GRAPH, manager)
        assert illegal == 0 and WIPING_GRAPH.is_legal_sequence([WIPING_GRAPH.initial, *map(int, acc)])
    assert extra["calibration"]["score"]["episodes"] == 2


def torch_cpu():
    import torch

    return torch.device("cpu")


def test_same_seed_same_weights_other_seed_differs(runs, tiny_dataset, tiny_configs, tmp_path):
    ref = _weights(runs["act"])
    assert run_cli(train_argv(tiny_dataset, "act", tmp_path / "again", tiny_configs)) == 0
    again = _weights(tmp_path / "again")
    assert ref.keys() == again.keys()
    for k in ref:
        np.testing.assert_array_equal(ref[k], again[k], err_msg=k)
    assert run_cli(train_argv(tiny_dataset, "act", tmp_path / "seed1", tiny_configs, seed=1)) == 0
    other = _weights(tmp_path / "seed1")
    assert any(not np.array_equal(ref[k], other[k]) for k in ref)


def test_killed_run_resumes_to_the_same_weights(runs, tiny_dataset, tiny_configs, tmp_path, monkeypatch):
    out = tmp_path / "resumed"
    argv = train_argv(tiny_dataset, "tract", out, tiny_configs)
    real_save = pipeline.save_stage_state

    def save_then_die(sdir, model, optimizer, step, done, seconds):
        real_save(sdir, model, optimizer, step, done, seconds)
        if sdir.name == "N2" and not done:
            raise KeyboardInterrupt  # killed right after N2's first mid-stage checkpoint

    monkeypatch.setattr(pipeline, "save_stage_state", save_then_die)
    assert run_cli(argv) == 130
    killed_after = json.loads((out / "stages" / "N2" / "state.json").read_text())["seconds"]
    assert not (out / "model.safetensors").exists()
    monkeypatch.setattr(pipeline, "save_stage_state", real_save)
    assert run_cli(argv) == 0
    ref, got = _weights(runs["tract"]), _weights(out)
    for k in ref:
        np.testing.assert_array_equal(ref[k], got[k], err_msg=k)
    summary = json.loads((out / "stages" / "N2" / "summary.json").read_text())
    assert summary["resumed_at"] == 6
    assert killed_after > 0 and summary["seconds_this_run"] > 0  # the stage's wall time spans both runs
    assert summary["seconds"] == pytest.approx(killed_after + summary["seconds_this_run"])
    steps = [(r["stage"], r["step"]) for r in read_metrics(out)]
    assert steps == [(r["stage"], r["step"]) for r in read_metrics(runs["tract"])]  # no duplicates
    # a finished run is left alone
    stamp = (out / "model.safetensors").stat().st_mtime_ns
    assert run_cli(argv) == 0 and (out / "model.safetensors").stat().st_mtime_ns == stamp


def test_bad_input_is_one_line(tiny_dataset, tiny_configs, tmp_path, capsys):
    assert run_cli(train_argv(tmp_path / "nope", "tract", tmp_path / "o1", tiny_configs)) == 2
    assert run_cli(train_argv(tiny_dataset, "diffusion", tmp_path / "o2", tiny_configs)) == 2
    (tmp_path / "o3").mkdir()
    (tmp_path / "o3" / "junk.txt").write_text("x")
    assert run_cli(train_argv(tiny_dataset, "act", tmp_path / "o3", tiny_configs)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("tract train: error: ") for line in err)
    assert "does not exist" in err[0] and "unknown arch" in err[1] and "not a tract training run" in err[2]


def test_the_trained_checkpoint_loads_for_its_world(runs):
    from tract_core.eval.checkpoints import load_policy

    loaded = load_policy(runs["tract"], device="cpu")
    assert loaded.cameras == CAMERAS and loaded.env_config().cameras == CAMERAS


def test_a_dataset_of_another_world_is_refused_in_one_line(tiny_dataset, tiny_configs, tmp_path, capsys):
    from tract_core.data.lerobot import LeRobotWriter

    two_views = tmp_path / "two_views"
    ep = synthetic_episode(wiping_phases(), image_size=16)
    del ep.images["overhead"]
    ep.meta |= {"source": "scripted", "benchmark": BENCHMARK, "scene": "fixed"}
    LeRobotWriter(two_views).append(ep)
    assert run_cli(train_argv(two_views, "act", tmp_path / "o1", tiny_configs)) == 2
    old = tmp_path / "old"
    shutil.copytree(tiny_dataset, old)
    info = json.loads((old / "meta/info.json").read_text())
    del info["tract"]  # a dataset recorded before the benchmark was
    (old / "meta/info.json").write_text(json.dumps(info))
    assert run_cli(train_argv(old, "act", tmp_path / "o2", tiny_configs)) == 2
    policy = tmp_path / "policy.json"
    policy.write_text(json.dumps({**json.loads(tiny_configs[0].read_text()), "cameras": ["wrist"]}))
    assert run_cli(train_argv(tiny_dataset, "act", tmp_path / "o3", (policy, tiny_configs[1]))) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("tract train: error: ") for line in err)
    assert "lacks camera(s) ['overhead']" in err[0]
    assert "recorded on benchmark wipe-v1, this is" in err[1] and "cameras through --train-config" in err[2]
    assert not any((tmp_path / o).exists() for o in ("o1", "o2", "o3"))


def test_a_different_run_in_the_same_out_is_refused(runs, tiny_dataset, tiny_configs, capsys):
    assert run_cli(train_argv(tiny_dataset, "tract", runs["tract"], tiny_configs, seed=5)) == 2
    assert "different training run" in capsys.readouterr().err


def test_a_longer_later_stage_keeps_the_earlier_stages(runs, tiny_dataset, tiny_configs, tmp_path, capsys):
    out = tmp_path / "longer_manager"
    shutil.copytree(runs["tract"], out)
    policy, _ = tiny_configs
    longer = json.loads(json.dumps(TINY_TRAIN))
    longer["stages"]["manager"]["steps"] = 50
    (tmp_path / "train.json").write_text(json.dumps(longer))
    n3_before = (out / "stages" / "N3" / "summary.json").read_text()
    assert run_cli(train_argv(tiny_dataset, "tract", out, (policy, tmp_path / "train.json"))) == 0
    assert "keeping stages N0, N1, N2, N3; retraining manager\n" in capsys.readouterr().err
    assert (out / "stages" / "N3" / "summary.json").read_text() == n3_before
    logs = [r for r in read_metrics(out) if r["split"] == "train"]
    manager_steps = [r["step"] for r in logs if r["stage"] == "manager"]
    assert manager_steps[-1] == 50 and len(manager_steps) == len(set(manager_steps))
    ref, got = _weights(runs["tract"]), _weights(out)
    nominal = [k for k in ref if not k.startswith("phase_heads.")]
    assert nominal and all(np.array_equal(ref[k], got[k]) for k in nominal)
    assert any(not np.array_equal(ref[k], got[k]) for k in ref if k.startswith("phase_heads."))


def test_removing_a_finished_stage_refits_it_and_what_follows(
    runs, tiny_dataset, tiny_configs, tmp_path, capsys
):
    out = tmp_path / "refit"
    shutil.copytree(runs["tract"], out)
    shutil.rmtree(out / "stages" / "N3")
    assert run_cli(train_argv(tiny_dataset, "tract", out, tiny_configs)) == 0
    assert "keeping stages N0, N1, N2; retraining N3, manager\n" in capsys.readouterr().err
    ref, got = _weights(runs["tract"]), _weights(out)
    for k in ref:  # same seed, same schedules: the refit is the original run, bit for bit
        np.testing.assert_array_equal(ref[k], got[k], err_msg=k)


def test_calib_data_recalibrates_on_held_out_demos(runs, tiny_dataset, tiny_configs, tmp_path, capsys):
    """--calib-data on a finished run keeps every weight and redoes only the Manager calibration,
    on the given demonstrations (normalised with the training set's statistics)."""
    from tract_core.data.lerobot import LeRobotWriter

    held = tmp_path / "held"
    writer = LeRobotWriter(held)
    for seed in (7, 8, 9):
        ep = synthetic_episode(wiping_phases(rework=seed == 8), image_size=16, seed=seed)
        ep.meta |= {"source": "scripted", "benchmark": BENCHMARK, "scene": "fixed"}
        writer.append(ep)
    out = tmp_path / "recalibrated"
    shutil.copytree(runs["tract"], out)
    before = json.loads((out / "config.json").read_text())["extra"]["calibration"]
    argv = [*train_argv(tiny_dataset, "tract", out, tiny_configs), "--calib-data", str(held)]
    assert run_cli(argv) == 0
    assert "keeping every stage; recalibrating the Manager\n" in capsys.readouterr().err
    after = json.loads((out / "config.json").read_text())["extra"]
    assert before["score"]["episodes"] == 2 and after["calibration"]["score"]["episodes"] == 3
    assert after["manager"] == after["calibration"]["config"]
    ref, got = _weights(runs["tract"]), _weights(out)
    assert all(np.array_equal(ref[k], got[k]) for k in ref)
    assert json.loads((out / "run.json").read_text())["calib_data"] == str(held.resolve())
    assert run_cli(argv) == 0 and "already trained" in capsys.readouterr().err


def test_init_from_keeps_the_nominal_stages_and_reproduces_the_manager_fit(
    runs, tiny_dataset, tiny_configs, tmp_path, capsys
):
    """--init-from a finished run: its nominal weights kept, the Manager stage, calibration and
    integrator refitted from the same initial Manager parameters, so the result is the run itself."""
    out = tmp_path / "again"
    argv = [*train_argv(tiny_dataset, "tract", out, tiny_configs), "--init-from", str(runs["tract"])]
    assert run_cli(argv) == 0
    ref, got = _weights(runs["tract"]), _weights(out)
    for k in ref:
        np.testing.assert_array_equal(ref[k], got[k], err_msg=k)
    stages = {r["stage"] for r in read_metrics(out)}
    assert stages == {"manager"}  # nothing before the freeze was trained again
    assert json.loads((out / "stages" / "N3" / "summary.json").read_text())["kept_from"] == "--init-from"
    extra = json.loads((out / "config.json").read_text())["extra"]
    assert extra["manager"] == json.loads((runs["tract"] / "config.json").read_text())["extra"]["manager"]
    assert "--init-from" in (out / "command.txt").read_text()


def test_init_from_may_change_only_the_manager_fields(runs, tiny_dataset, tiny_configs, tmp_path, capsys):
    policy, train = tiny_configs
    trunk = tmp_path / "trunk.json"
    trunk.write_text(json.dumps({**json.loads(policy.read_text()), "rework_evidence": "trunk"}))
    out = tmp_path / "trunk"
    argv = [*train_argv(tiny_dataset, "tract", out, (trunk, train)), "--init-from", str(runs["tract"])]
    assert run_cli(argv) == 0
    ref, got = _weights(runs["tract"]), _weights(out)
    assert all(np.array_equal(ref[k], got[k]) for k in ref if not k.startswith("phase_heads."))
    assert not any(k.startswith("phase_heads.ink.") for k in got)
    assert load_checkpoint(out)[1].rework_evidence == "trunk"
    capsys.readouterr()
    wider = tmp_path / "wider.json"
    wider.write_text(json.dumps({**json.loads(policy.read_text()), "d_model": 64}))
    argv = [
        *train_argv(tiny_dataset, "tract", tmp_path / "o1", (wider, train)),
        "--init-from",
        str(runs["tract"]),
    ]
    assert run_cli(argv) == 2
    argv = [
        *train_argv(tiny_dataset, "flat", tmp_path / "o2", tiny_configs),
        "--init-from",
        str(runs["tract"]),
    ]
    assert run_cli(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("tract train: error: ") for line in err)
    assert "d_model cannot change" in err[0] and "is a tract checkpoint, not flat" in err[1]
    assert not (tmp_path / "o1").exists() and not (tmp_path / "o2").exists()
