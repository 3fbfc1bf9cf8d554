"""The shipped checkpoints load, are small, record their command, and route monotonically."""

import numpy as np
import pytest

from tract_core.eval.checkpoints import default_checkpoint_root, load_policy
from tract_core.policy.config import ARCHS
from tract_core.sim.env import WipeEnv

ROOT = default_checkpoint_root()


@pytest.mark.parametrize("arch", ARCHS)
def test_shipped_checkpoint_is_complete(arch):
    d = ROOT / arch
    assert (d / "model.safetensors").stat().st_size <= 15 * 2**20
    assert (d / "command.txt").read_text().startswith(f"tract train --data data/default --arch {arch} ")
    loaded = load_policy(d, device="cpu")
    assert loaded.policy.uses_phase == (arch != "act")
    if arch != "act":  # fitted by the calibration and after the freeze
        assert loaded.manager is not None
    if arch in ("flat", "tract"):
        assert loaded.integrator is not None


def test_shipped_tract_gamma_is_monotone_on_real_observations():
    loaded = load_policy(ROOT / "tract", device="cpu")
    env = WipeEnv(loaded.env_config(time_limit=60))
    loop = loaded.loop(env, "TF")
    loop.reset(seed=5)
    try:
        for _ in range(40):
            rec = loop.tick()
            assert np.all(np.diff(rec.gamma) >= 0) and rec.gamma[0] >= 0.0 and rec.gamma[-1] <= 1.0 + 1e-6
            assert rec.k_t is not None and 0 <= rec.k_t <= len(rec.gamma)
    finally:
        env.close()
