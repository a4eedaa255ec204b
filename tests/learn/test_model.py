"""The network and its file: shapes, any frame size, save and load, and refusals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from luvd.learn.model import Model, ModelError, UNet, to_input


def test_unet_keeps_the_resolution_and_gives_one_channel_per_class() -> None:
    net = UNet(3, 2, depth=3, base=8)
    out = net(torch.zeros(2, 3, 32, 48))
    assert out.shape == (2, 2, 32, 48)
    with pytest.raises(ValueError, match="depth"):
        UNet(depth=0)


def test_input_is_rgb_centred_and_channels_last() -> None:
    bgr = np.zeros((4, 6, 3), np.uint8)
    bgr[..., 0] = 255  # blue
    x = to_input(bgr)
    assert x.shape == (1, 3, 4, 6) and x.is_contiguous(memory_format=torch.channels_last)
    assert float(x[0, 2].mean()) == pytest.approx(0.5) and float(x[0, 0].mean()) == pytest.approx(-0.5)


def test_predict_takes_any_frame_size_and_the_file_round_trips(tmp_path: Path) -> None:
    model = Model.new("seg", ["cable", "needle"], depth=3, base=8, card={"dataset": "x"})
    image = np.random.default_rng(0).integers(0, 256, (37, 51, 3), dtype=np.uint8)
    probs = model.predict(image)
    assert probs.shape == (2, 37, 51) and probs.dtype == np.float32 and 0.0 <= probs.min() <= probs.max() <= 1.0
    assert model.predict(np.stack([image, image])).shape == (2, 2, 37, 51)
    path = tmp_path / "m.pt"
    model.save(path)
    back = Model.load(path)
    assert (back.task, back.classes, back.arch, back.card) == (model.task, model.classes, model.arch, model.card)
    assert np.allclose(back.predict(image), probs, atol=1e-4)


def test_bad_model_files_are_refused_with_the_reason(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="no such model file.*luvd train"):
        Model.load(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a model")
    with pytest.raises(ModelError, match="not a luvd model file"):
        Model.load(tmp_path / "junk.pt")
    torch.save({"format": "luvd-model", "v": 99}, tmp_path / "future.pt")
    with pytest.raises(ModelError, match="v99"):
        Model.load(tmp_path / "future.pt")
    with pytest.raises(ModelError, match="task"):
        Model.new("depth", ["cable"])  # type: ignore[arg-type]


def test_cut_at_moves_each_channels_cut_to_one_half() -> None:
    torch.manual_seed(0)
    net = UNet(3, 3, depth=2, base=4).eval()
    x = torch.randn(2, 3, 32, 32)
    with torch.no_grad():
        before = torch.sigmoid(net(x))
        cuts = [float(before[:, c].median()) for c in range(3)]  # cuts that split each channel's pixels
        net.cut_at(cuts)
        after = torch.sigmoid(net(x))
    for c, t in enumerate(cuts):
        clear = (before[:, c] - t).abs() > 1e-5  # float32 rounding decides the pixels right at the cut
        assert torch.equal((after[:, c] > 0.5)[clear], (before[:, c] > t)[clear])
        assert not torch.equal(after[:, c] > 0.5, before[:, c] > 0.5)  # the cut did move
    with pytest.raises(ValueError, match="one threshold"):
        net.cut_at([0.5, 0.5])
    with pytest.raises(ValueError, match="one threshold"):
        net.cut_at([0.0, 0.5, 1.0])
