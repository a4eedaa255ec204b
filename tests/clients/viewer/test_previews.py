"""Display pictures: sizes, colours, and masks that stay visible when shrunk."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from luvd_clients.viewer import previews


def test_the_palette_gives_the_rig_classes_distinct_colours_in_order_and_newcomers_the_next() -> None:
    palette = previews.Palette(["towel", "cable", "needle"])
    assert [palette.bgr(n) for n in ("towel", "cable", "needle")] == list(previews.PALETTE[:3])
    assert palette.bgr("tool") == previews.PALETTE[3]
    assert palette.bgr("cable") == previews.PALETTE[1]  # asked again: unchanged
    again = previews.Palette(["towel", "cable", "needle"])
    assert again.css("needle") == palette.css("needle")
    b, g, r = previews.PALETTE[0]
    assert palette.css("towel") == f"#{r:02x}{g:02x}{b:02x}"


@pytest.mark.parametrize(
    ("shape", "width", "out"),
    [((360, 640, 3), 320, (180, 320, 3)), ((100, 200, 3), 640, (100, 200, 3)), ((720, 1280), 640, (360, 640, 3))],
)
def test_fit_shrinks_to_the_width_keeps_the_aspect_and_never_enlarges(
    shape: tuple[int, ...], width: int, out: tuple[int, ...]
) -> None:
    image = np.full(shape, 77, np.uint8)
    small = previews.fit(image, width)
    assert small.shape == out and small.dtype == np.uint8
    assert int(small[0, 0, 0]) == 77


def test_fit_shows_16_bit_frames_in_8_bits() -> None:
    small = previews.fit(np.full((10, 10, 3), 0x4000, np.uint16), 10)
    assert small.dtype == np.uint8 and int(small[5, 5, 1]) == 0x40


def test_a_jpeg_decodes_to_the_image() -> None:
    image = np.zeros((60, 80, 3), np.uint8)
    image[:, 40:] = (0, 0, 255)
    back = cv2.imdecode(np.frombuffer(previews.jpeg(image, 90), np.uint8), cv2.IMREAD_COLOR)
    assert back.shape == image.shape
    assert np.abs(back.astype(int) - image.astype(int)).mean() < 4


def test_the_overlay_is_transparent_outside_the_mask_and_a_one_pixel_line_survives_shrinking() -> None:
    palette = previews.Palette(["needle", "towel"])
    needle = np.zeros((360, 640), np.uint8)
    needle[100, 50:600] = 255  # 1 px across: a third of it survives INTER_AREA at 1/3 size
    towel = np.zeros((360, 640), np.uint8)
    towel[200:300, 100:200] = 255
    png = previews.overlay_png(palette, {"needle": needle, "towel": towel}, (120, 213))
    rgba = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    assert rgba.shape == (120, 213, 4)
    assert rgba[5, 5, 3] == 0  # nothing there
    row = round(100 * 120 / 360)
    assert (rgba[row - 1 : row + 2, 20:190, 3] > 0).any(axis=0).all()  # the needle, unbroken
    assert tuple(rgba[row - 1 : row + 2, 100, :3][rgba[row - 1 : row + 2, 100, 3] > 0][0]) == palette.bgr("needle")
    assert tuple(rgba[83, 50, :3]) == palette.bgr("towel") and rgba[83, 50, 3] >= previews.FILL_ALPHA


def test_keypoints_are_drawn_as_rings() -> None:
    palette = previews.Palette()
    png = previews.overlay_png(palette, {"corner": np.zeros((50, 50), np.uint8)}, (50, 50), {"corner": [(25.0, 25.0)]})
    rgba = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    assert rgba[25, 30, 3] == 255 and rgba[25, 25, 3] == 0  # on the ring, not in its middle


def test_blend_tints_only_the_masked_pixels() -> None:
    palette = previews.Palette(["towel"])
    image = np.full((40, 40, 3), 100, np.uint8)
    mask = np.zeros((40, 40), np.uint8)
    mask[10:30, 10:30] = 255
    out = previews.blend(palette, image, {"towel": mask})
    assert (out[0:8] == 100).all() and (out[:, 0:8] == 100).all()
    assert not (out[20, 20] == 100).all()
    assert image[20, 20, 0] == 100  # the input is left alone
