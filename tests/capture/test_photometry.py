"""Frame statistics: thumbnails, brightness ratios and motion scores."""

from __future__ import annotations

import numpy as np
import pytest

from luvd import scenes
from luvd.cameras.base import Frame
from luvd.capture.photometry import SATURATED, THUMB_WIDTH, Look, glowing, look, motion, ratio
from luvd.config.capture import VerifyConfig

#: The verifier's defaults: a pixel moved if it changed this many levels, and
#: the scene moved if more than this fraction of pixels did.
THRESHOLD = VerifyConfig().motion_threshold
MOTION_FRACTION = VerifyConfig().motion_fraction


def frame_of(image: np.ndarray) -> Frame:
    return Frame(image, 0.0, 0.0, 0)


def grey(values: np.ndarray) -> Look:
    """A look at a grey BGR image THUMB_WIDTH wide, so its thumbnail is the image itself."""
    v = np.asarray(values, np.uint8)
    assert v.shape[1] == THUMB_WIDTH
    return look(frame_of(np.repeat(v[:, :, None], 3, axis=2)))


# --------------------------------------------------------------------------- look


def test_look_makes_a_small_thumbnail_with_the_mean_level() -> None:
    image = np.zeros((360, 640, 3), np.uint8)
    image[:, :320] = 200  # left half bright, in every channel
    lk = look(frame_of(image))
    assert lk.thumb.shape == (90, 160)
    assert lk.thumb.dtype == np.float32
    assert lk.level == pytest.approx(100.0, abs=0.5)
    assert lk.thumb[:, :79].min() == pytest.approx(200.0, abs=0.5)
    assert lk.thumb[:, 81:].max() == pytest.approx(0.0, abs=0.5)
    assert lk.t_start == lk.frame.t_start
    # Block averaging keeps a thin bright line visible, at its share of a block.
    image = np.zeros((360, 640, 3), np.uint8)
    image[:, 100] = 240
    assert look(frame_of(image)).thumb.max() == pytest.approx(60.0, abs=2.0)


def test_look_keeps_small_frames_and_uses_luma() -> None:
    image = np.zeros((50, 100, 3), np.uint8)
    image[..., 1] = 100  # pure green
    lk = look(frame_of(image))
    assert lk.thumb.shape == (50, 100)
    assert lk.level == pytest.approx(0.587 * 100, abs=1.0)  # BT.601 luma of green
    mono = look(frame_of(np.full((50, 100), 80, np.uint8)))
    assert mono.level == pytest.approx(80.0)


# --------------------------------------------------------------------------- ratio


def test_ratio_of_uniform_frames() -> None:
    a = grey(np.full((90, THUMB_WIDTH), 100))
    b = grey(np.full((90, THUMB_WIDTH), 50))
    assert ratio(a, b) == pytest.approx(0.5)
    assert ratio(b, a) == pytest.approx(2.0)
    assert ratio(a, a) == pytest.approx(1.0)


def test_ratio_ignores_saturated_pixels() -> None:
    rng = np.random.default_rng(3)
    base = rng.uniform(40, 200, (90, THUMB_WIDTH))
    short = grey(base)
    long = grey(np.minimum(base * 2.0, 255))  # twice the exposure: the bright half clips
    assert (long.thumb >= SATURATED).mean() > 0.3
    naive = long.level / short.level
    assert naive < 1.8  # what clipping does to plain means
    assert ratio(short, long) == pytest.approx(2.0, rel=0.01)
    assert ratio(long, short) == pytest.approx(0.5, rel=0.01)


def test_ratio_leaves_out_pixels_saturated_in_either_frame() -> None:
    a = np.full((90, THUMB_WIDTH), 100)
    b = np.full((90, THUMB_WIDTH), 120)
    a[:10] = 255  # saturated in a only: b's pixels there must not count
    b[80:] = 255  # saturated in b only
    assert ratio(grey(a), grey(b)) == pytest.approx(1.2)


def test_ratio_leaves_out_ignored_pixels_unless_nothing_would_be_left() -> None:
    a = np.full((90, THUMB_WIDTH), 100)
    b = np.full((90, THUMB_WIDTH), 110)
    b[:30] = 200  # glow caught in b only
    glow = np.zeros((90, THUMB_WIDTH), bool)
    glow[:30] = True
    assert ratio(grey(a), grey(b)) > 1.3
    assert ratio(grey(a), grey(b), ignore=glow) == pytest.approx(1.1)
    everything = np.ones((90, THUMB_WIDTH), bool)
    assert ratio(grey(a), grey(b), ignore=everything) == ratio(grey(a), grey(b))


def test_ratio_edge_cases() -> None:
    white = grey(np.full((90, THUMB_WIDTH), 255))
    half = grey(np.full((90, THUMB_WIDTH), 128))
    black = grey(np.zeros((90, THUMB_WIDTH)))
    # Saturated everywhere in one frame: fall back to the plain means.
    assert ratio(white, white) == pytest.approx(1.0)
    assert ratio(half, white) == pytest.approx(255 / 128)
    assert ratio(black, black) == 0.0
    assert ratio(black, half) == float("inf")
    assert ratio(half, black) == 0.0


# --------------------------------------------------------------------------- motion


@pytest.fixture(scope="module")
def scene() -> scenes.Scene:
    return scenes.generate_scene("mixed", 0, 320, 180)


def shoot(sc: scenes.Scene, lighting: str, exposure: float, rng: np.random.Generator) -> Look:
    white, uv = (1.0, 0.0) if lighting == "white" else (0.0, 1.0)
    image = scenes.render(sc, white=white, uv=uv, ambient=0.02, exposure=exposure, gain=1.0, noise=2.0, rng=rng)
    return look(frame_of(image))


@pytest.mark.parametrize("lighting", ["white", "uv"])
def test_motion_is_noise_free_for_a_still_scene_and_high_for_a_moved_one(scene, lighting) -> None:
    rng = np.random.default_rng(5)
    a = shoot(scene, lighting, 1.0, rng)
    b = shoot(scene, lighting, 1.0, rng)
    moved = shoot(scene.shifted(6, 4), lighting, 1.0, rng)
    assert not np.array_equal(a.thumb, b.thumb)  # the noise is real
    assert motion(a, b, gain=1.0, threshold=THRESHOLD) < MOTION_FRACTION / 4
    assert motion(a, moved, gain=1.0, threshold=THRESHOLD) > 5 * MOTION_FRACTION
    assert motion(moved, a, gain=1.0, threshold=THRESHOLD) > 5 * MOTION_FRACTION


@pytest.mark.parametrize("lighting", ["white", "uv"])
@pytest.mark.parametrize("exposure", [0.4, 0.6])
def test_motion_across_exposures_with_the_right_gain(scene, lighting, exposure) -> None:
    rng = np.random.default_rng(7)
    full = shoot(scene, lighting, 1.0, rng)
    short = shoot(scene, lighting, exposure, rng)
    moved = shoot(scene.shifted(6, 4), lighting, exposure, rng)
    # The gain is the exposure ratio, which ratio() measures (roughly, in dim frames).
    assert ratio(full, short) == pytest.approx(exposure, rel=0.01 if lighting == "white" else 0.1)
    gain = exposure
    assert motion(full, short, gain=gain, threshold=THRESHOLD) < MOTION_FRACTION / 4
    assert motion(full, moved, gain=gain, threshold=THRESHOLD) > 5 * MOTION_FRACTION
    # Scaling the other way round works too.
    assert motion(short, full, gain=1.0 / gain, threshold=THRESHOLD) < MOTION_FRACTION / 4
    assert motion(moved, full, gain=1.0 / gain, threshold=THRESHOLD) > 5 * MOTION_FRACTION


@pytest.mark.parametrize("exposure", [0.4, 0.6])
def test_motion_with_the_measured_gain_under_white(scene, exposure) -> None:
    """What the verifier does with bridge frames: the gain comes from ratio()."""
    rng = np.random.default_rng(13)
    full = shoot(scene, "white", 1.0, rng)
    short = shoot(scene, "white", exposure, rng)
    moved = shoot(scene.shifted(6, 4), "white", exposure, rng)
    assert motion(full, short, gain=ratio(full, short), threshold=THRESHOLD) < MOTION_FRACTION / 4
    assert motion(full, moved, gain=ratio(full, moved), threshold=THRESHOLD) > 5 * MOTION_FRACTION


def test_motion_on_a_dim_uv_pair_needs_the_gain(scene) -> None:
    """Under UV most of the frame is dim, so a wrong gain shows up as change."""
    rng = np.random.default_rng(9)
    full = shoot(scene, "uv", 1.0, rng)
    short = shoot(scene, "uv", 0.4, rng)
    assert motion(full, short, gain=1.0, threshold=THRESHOLD) > 5 * MOTION_FRACTION


def test_motion_skips_saturated_pixels() -> None:
    rng = np.random.default_rng(11)
    base = rng.uniform(60, 120, (90, THUMB_WIDTH))
    a = grey(base)
    b = base * 2.0
    b[:, :40] = 255  # clipped in the longer exposure: says nothing about motion
    assert motion(a, grey(np.minimum(b, 255)), gain=2.0, threshold=THRESHOLD) == pytest.approx(0.0, abs=1e-3)
    white = grey(np.full((90, THUMB_WIDTH), 255))
    assert motion(white, white, gain=1.0, threshold=THRESHOLD) == 0.0  # nothing left to compare


def test_glow_is_judged_against_reflectance_given_the_std_frame() -> None:
    """The lamps' leak lights a white table under UV: dim paint on a dark part is no brighter than the
    table, but far brighter than its reflectance explains."""
    std = np.full((90, 160), 200.0)
    std[40:50, 40:60] = 20.0  # a dark cable
    uv = std * 0.1  # the leak: a tenth of what each surface reflects
    uv[40:50, 40:60] = 22.0  # paint on the dark cable: as bright as the table, ten times its leak
    uv_look, std_look = grey(uv), grey(std)
    assert not glowing(uv_look)[45, 50]  # by brightness alone, nothing glows
    mask = glowing(uv_look, std_look)
    assert mask[45, 50] and not mask[10, 10]
