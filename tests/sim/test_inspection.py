"""What an inspection sees: the overhead view and ``inspection.read_ink`` on real renders."""

from contextlib import contextmanager

import numpy as np
import pytest

from tract_core.sim.env import EnvConfig, WipeEnv
from tract_core.sim.expert import ExpertConfig
from tract_core.sim.inspection import _LUMA, board_pixels, read_ink, visible_ink_cm2

THRESHOLD = ExpertConfig().rework_ink_cm2


@pytest.fixture(scope="module")
def env():
    e = WipeEnv(EnvConfig(render=False))
    yield e
    e.close()


@contextmanager
def robot_hidden(env: WipeEnv):
    """The overhead view with the arm (above the board at the home posture) not drawn."""
    m = env.model
    robot = np.isin(m.geom_bodyid, env.ids.robot_bodies)
    rgba = m.geom_rgba[robot].copy()
    m.geom_rgba[robot, 3] = 0.0
    try:
        yield
    finally:
        m.geom_rgba[robot] = rgba


def _truth(env: WipeEnv) -> tuple[float, np.ndarray]:
    """(dirt area [cm²], [x_lo, y_lo, x_hi, y_hi] of the dirty texels [m]) from the privileged mask."""
    dirt = env.dirt
    xs, ys = dirt.texel_centers()
    r, c = np.nonzero(dirt.mask)
    h = dirt.pitch / 2
    box = np.array([xs[c].min() - h, ys[r].min() - h, xs[c].max() + h, ys[r].max() + h])
    return float(dirt.mask.sum() * dirt.pitch**2 * 1e4), box


@pytest.mark.parametrize("size", [64, 128])
def test_overhead_view_frames_the_board(env, size):
    """Straight down at the board centre: the board fills the image but for the margin, where
    ``board_pixels`` says it is."""
    env.reset(seed=0)
    env.dirt.keep(np.zeros_like(env.dirt.mask))
    with robot_hidden(env):
        im = env.render_camera("overhead", size)
    lum = im.astype(float) @ _LUMA
    inside, xy, m = board_pixels(env.config.scene, size, inset=0.0)
    sc = env.config.scene
    assert m == pytest.approx(2 * (sc.board_half + sc.overhead_margin) / size)
    margin = round(sc.overhead_margin / m)
    assert not inside[:margin].any() and inside[margin : size - margin, margin : size - margin].all()
    assert xy[0, -1, 0] > xy[0, 0, 0] and xy[0, 0, 1] > xy[-1, 0, 1]  # columns go +x, rows go -y
    board = lum > 0.5 * (lum[inside].mean() + lum[~inside].mean())
    assert np.array_equal(board, inside)
    assert np.ptp(lum[inside]) < 2.0  # evenly lit: one clean luminance


def test_read_ink_measures_the_marker(env):
    """With nothing between the camera and the board, the visible ink is the marker's area, and the
    box spans the marker (to within a pixel); an erased board reads nothing."""
    sc = env.config.scene
    for seed in range(3):
        env.reset(seed=seed)
        area, box = _truth(env)
        assert area > 10.0
        with robot_hidden(env):
            for size in (64, 128):
                seen = read_ink(env.render_camera("overhead", size), sc)
                px = board_pixels(sc, size)[2]
                assert seen.area_cm2 == pytest.approx(area, rel=0.1)
                assert seen.box is not None
                lo, hi = seen.box[:2], seen.box[2:]
                assert np.all(lo <= box[:2] + px) and np.all(hi >= box[2:] - px)  # contains the marker
                assert np.all(lo >= box[:2] - px) and np.all(hi <= box[2:] + px)  # and not more
            half = env.dirt.mask.copy()  # erase the left (-x) half: half-ish the ink, box moves right
            xs, _ = env.dirt.texel_centers()
            mid = 0.5 * (box[0] + box[2])
            half[:, xs < mid] = False
            env.dirt.keep(half)
            part, part_box = _truth(env)
            seen = read_ink(env.render_camera("overhead"), sc)
            px = board_pixels(sc, 64)[2]
            assert seen.area_cm2 == pytest.approx(part, rel=0.1)
            assert part_box[0] >= mid - env.dirt.pitch and np.allclose(seen.box, part_box, rtol=0, atol=px)
            env.dirt.keep(np.zeros_like(env.dirt.mask))
            clean = read_ink(env.render_camera("overhead"), sc)
        assert clean.area_cm2 < 0.05 and clean.box is None


def test_the_arm_over_the_board_reads_as_ink(env):
    """Why the expert steps back to inspect: at the home posture the arm hangs over the board, and a
    clean board then reads far above the re-wipe threshold."""
    env.reset(seed=0)
    env.dirt.keep(np.zeros_like(env.dirt.mask))
    assert read_ink(env.render_camera("overhead"), env.config.scene).area_cm2 > 10 * THRESHOLD


def test_visible_ink_of_a_frame_stack_is_read_ink_of_each_frame(env):
    """The ink target of training (``visible_ink_cm2`` over [T, S, S, 3]) is the expert's reading."""
    sc = env.config.scene
    env.reset(seed=1)
    dirty = env.render_camera("overhead")
    env.dirt.keep(np.zeros_like(env.dirt.mask))
    clean = env.render_camera("overhead")
    spotted = clean.copy()
    spotted[30:33, 30:33] = (0.4 * spotted[30:33, 30:33]).astype(np.uint8)
    frames = np.stack([dirty, clean, spotted])
    areas = visible_ink_cm2(frames, sc)
    assert areas.shape == (3,)
    np.testing.assert_allclose(areas, [read_ink(f, sc).area_cm2 for f in frames], rtol=1e-12)
    assert areas[0] > 10.0 and areas[1] < areas[2]
