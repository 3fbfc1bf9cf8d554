import mujoco
import numpy as np
import pytest

from tract_core.sim.dirt import CLEAN_RGB, INK_RGB, DirtLayer
from tract_core.sim.env import EnvConfig, WipeEnv


def _place_pad(env: WipeEnv, xy, z_gap: float) -> None:
    """Put the (free, level) tool with its pad bottom z_gap above the board top at xy."""
    d, ids = env.data, env.ids
    q = ids.tool_qpos
    pz = env.config.scene.pad_half[2]
    d.qpos[q : q + 7] = (*xy, env.config.scene.board_thickness + pz + z_gap, 1.0, 0.0, 0.0, 0.0)
    mujoco.mj_forward(env.model, d)


def _full_dirt(env: WipeEnv) -> DirtLayer:
    dirt = env.dirt
    dirt.mask[:] = True
    dirt.texture[:] = INK_RGB
    dirt.initial = dirt.mask.size
    return dirt


def test_pattern_is_seeded_and_painted():
    env = WipeEnv()
    env.dirt.reset(np.random.default_rng(1))
    a = env.dirt.mask.copy()
    env.dirt.reset(np.random.default_rng(1))
    assert np.array_equal(a, env.dirt.mask)
    env.dirt.reset(np.random.default_rng(2))
    assert not np.array_equal(a, env.dirt.mask)
    frac = env.dirt.mask.mean()
    assert 0.01 < frac < 0.5
    assert np.all(env.dirt.texture[env.dirt.mask] == INK_RGB)
    assert np.all(env.dirt.texture[~env.dirt.mask] == CLEAN_RGB)
    # the texture is a view of the model: edits reach the renderer
    t = env.ids.dirt_tex
    adr = env.model.tex_adr[t]
    assert np.shares_memory(env.dirt.texture, env.model.tex_data[adr:])
    env.close()


def test_wipes_only_under_pressing_pad():
    env = WipeEnv()
    dirt = _full_dirt(env)
    xy = (0.55, 0.10)
    _place_pad(env, xy, 0.0)
    v = dirt.version
    assert not dirt.wipe(env.data, normal_force=1.0)  # below min_force: nothing
    assert dirt.remaining == 1.0 and dirt.version == v
    _place_pad(env, xy, 0.01)  # pressing force but the pad is 1 cm up: nothing under it touches
    assert not dirt.wipe(env.data, normal_force=20.0)
    _place_pad(env, xy, 0.0)
    assert dirt.wipe(env.data, normal_force=20.0)
    assert dirt.version == v + 1
    # cleared area == pad footprint (10 x 7 cm), at the pad's place
    px, py = env.config.scene.pad_half[:2]
    cleared = (~dirt.mask).sum() * dirt.pitch**2
    assert abs(cleared - 4 * px * py) < 0.05 * 4 * px * py
    xs, ys = dirt.texel_centers()
    X, Y = np.meshgrid(xs, ys)
    inside = (np.abs(X - xy[0]) < px - dirt.pitch) & (np.abs(Y - xy[1]) < py - dirt.pitch)
    outside = (np.abs(X - xy[0]) > px + dirt.pitch) | (np.abs(Y - xy[1]) > py + dirt.pitch)
    assert not dirt.mask[inside].any() and dirt.mask[outside].all()
    assert np.all(dirt.texture[~dirt.mask] == CLEAN_RGB)
    env.close()


def test_tilted_pad_wipes_only_where_it_touches():
    env = WipeEnv()
    dirt = _full_dirt(env)
    _place_pad(env, (0.55, 0.10), 0.0)
    d, ids = env.data, env.ids
    q = ids.tool_qpos
    ang = 0.1  # rotate about y: the +x half rises up to 5 mm, the -x half sinks into the board
    d.qpos[q + 3 : q + 7] = (np.cos(ang / 2), 0.0, np.sin(-ang / 2), 0.0)
    mujoco.mj_forward(env.model, d)
    assert dirt.wipe(d, normal_force=20.0)
    xs, _ = dirt.texel_centers()
    cols = ~dirt.mask.all(axis=0)
    assert xs[cols].max() < 0.55 + 0.03  # the raised end left its dirt
    assert xs[cols].min() < 0.55 - 0.04
    env.close()


def test_keep_replaces_the_dirt():
    """``keep`` makes a mask the dirt: mask, texture and version change, ``initial`` does not, and the
    renderer shows the new marker (the version bump triggers the texture upload)."""
    env = WipeEnv(EnvConfig(render=False))
    env.reset(seed=0)
    dirt = env.dirt
    full, initial, v = dirt.mask.copy(), dirt.initial, dirt.version
    assert initial == full.sum()
    dark = lambda: (env.render_board().mean(axis=2) < 100).mean()  # noqa: E731
    assert dark() == pytest.approx(full.mean(), abs=0.02)
    part = full.copy()
    part[:, : part.shape[1] // 2 + 10] = False  # erase the left half and a bit
    assert 0 < part.sum() < full.sum()
    kept = part.copy()
    dirt.keep(part)
    part[:] = False  # keep copied the mask
    assert np.array_equal(dirt.mask, kept) and dirt.version == v + 1 and dirt.initial == initial
    assert dirt.remaining == pytest.approx(kept.sum() / initial)
    assert np.all(dirt.texture[kept] == INK_RGB) and np.all(dirt.texture[~kept] == CLEAN_RGB)
    assert dark() == pytest.approx(kept.mean(), abs=0.02) and dark() < full.mean() - 0.01
    dirt.keep(np.zeros_like(full))
    assert dirt.version == v + 2 and dirt.remaining == 0.0 and dirt.initial == initial
    assert np.all(dirt.texture == CLEAN_RGB) and dark() == 0.0
    env.close()
