"""The network and its file: a U-Net in plain torch, saved with what it was trained for.

Plain torch, because torchvision's PyPI build is a CUDA one that does not
import beside the CPU torch, and timm or segmentation-models-pytorch pull
a multi-GB CUDA torch. The default U-Net (:mod:`luvd.learn.recipe`: base
width 8, depth 4) has about 0.49 M parameters and runs a 640x360 frame in
about 60 ms in fp32 on 2 AVX2 cores; base 16 has 1.9 M and takes 150 ms.

One output channel per class: a mask's logit for ``seg`` models, a
keypoint heatmap's logit for ``keypoints`` models. The file is one
``torch.save`` of a plain dict (``format``, ``v``, ``arch``, ``task``,
``classes``, ``card``, ``state_dict``), loaded with ``weights_only=True``:
a model file cannot run code.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Literal

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from luvd.errors import LuvdError
from luvd.learn import recipe

Task = Literal["seg", "keypoints"]
TASKS: Final = ("seg", "keypoints")
FORMAT: Final = "luvd-model"
FORMAT_VERSION: Final = 1


class ModelError(LuvdError):
    """A model file that cannot be used: missing, of another format, or not matching its card."""


# --------------------------------------------------------------------------
# The network.


class _Block(nn.Sequential):
    """Two 3x3 convolutions with batch norm and ReLU: the U-Net's unit."""

    def __init__(self, cin: int, cout: int) -> None:
        super().__init__(
            nn.Conv2d(cin, cout, 3, padding=1, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True),
            nn.Conv2d(cout, cout, 3, padding=1, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True),
        )


class UNet(nn.Module):
    """U-Net: ``depth`` halvings, ``base`` channels at full resolution, doubling per level.

    Input ``N x in_channels x H x W`` with ``H`` and ``W`` multiples of
    ``2 ** depth`` (:func:`predict` pads for you); output logits
    ``N x out_channels x H x W``.
    """

    def __init__(
        self, in_channels: int = 3, out_channels: int = 1, *, depth: int = recipe.DEPTH, base: int = recipe.BASE
    ) -> None:
        super().__init__()
        if not 1 <= depth <= 6:
            raise ValueError(f"depth must be 1 to 6, got {depth}")
        if not 4 <= base <= 128:
            raise ValueError(f"base must be 4 to 128, got {base}")
        widths = [base * 2**i for i in range(depth + 1)]
        self.depth = depth
        self.encoder = nn.ModuleList([_Block(in_channels, widths[0])])
        self.encoder.extend(_Block(widths[i], widths[i + 1]) for i in range(depth))
        self.up = nn.ModuleList(
            nn.ConvTranspose2d(widths[i + 1], widths[i], 2, stride=2) for i in reversed(range(depth))
        )
        self.decoder = nn.ModuleList(_Block(2 * widths[i], widths[i]) for i in reversed(range(depth)))
        self.head = nn.Conv2d(widths[0], out_channels, 1)

    @property
    def multiple(self) -> int:
        """What the input's height and width must be multiples of."""
        return 2**self.depth

    @torch.no_grad()
    def cut_at(self, thresholds: Sequence[float]) -> None:
        """Move each output channel's cut from probability ``thresholds[c]`` to 0.5.

        Every consumer of a model (``luvd eval``, ``luvd infer``, the
        predictions on the bus) cuts at one threshold; a thin class such as
        a needle is best cut lower than a broad one. Lowering the head's
        bias by ``logit(t)`` makes ``sigmoid(out) > 0.5`` exactly where the
        old output was above ``t``, so the choice travels inside the weights.
        """
        if len(thresholds) != self.head.out_channels or not all(0.0 < t < 1.0 for t in thresholds):
            raise ValueError(f"one threshold in (0, 1) per output channel, got {list(thresholds)}")
        assert self.head.bias is not None  # the head is built with a bias
        t = torch.tensor(thresholds, dtype=self.head.bias.dtype)
        self.head.bias -= torch.log(t / (1.0 - t))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = []
        for i, block in enumerate(self.encoder):
            x = block(x if i == 0 else F.max_pool2d(x, 2))
            skips.append(x)
        skips.pop()
        for up, block in zip(self.up, self.decoder):
            x = block(torch.cat([skips.pop(), up(x)], dim=1))
        return self.head(x)


# --------------------------------------------------------------------------
# CPU speed.


def bf16_supported() -> bool:
    """Whether bf16 autocast pays here: AVX-512 (with AMX-BF16 on this machine) gives 3-4x."""
    return torch.backends.cpu.get_cpu_capability() in ("AVX512", "AVX512_BF16", "AMX")


@contextlib.contextmanager
def fast_cpu(enabled: bool = True) -> Iterator[None]:
    """bf16 autocast on CPUs that support it (a no-op elsewhere)."""
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=enabled and bf16_supported()):
        yield


def to_input(images_bgr: np.ndarray) -> torch.Tensor:
    """``N x H x W x 3`` (or one ``H x W x 3``) uint8 BGR -> ``N x 3 x H x W`` float RGB in [-0.5, 0.5], channels_last."""
    array = images_bgr if images_bgr.ndim == 4 else images_bgr[None]
    if array.shape[-1] != 3:
        raise ValueError(f"images must be H x W x 3 BGR, got shape {images_bgr.shape}")
    rgb = torch.from_numpy(np.ascontiguousarray(array[..., ::-1]))
    x = rgb.permute(0, 3, 1, 2).float().div_(255.0).sub_(0.5)
    return x.contiguous(memory_format=torch.channels_last)


# --------------------------------------------------------------------------
# The file.


@dataclass
class Model:
    """A network and what it was trained for."""

    net: UNet
    task: Task
    classes: list[str]
    arch: dict[str, int]
    #: The model card: dataset, classes, threshold hash, training settings, metrics.
    card: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def new(
        cls,
        task: Task,
        classes: list[str],
        *,
        depth: int = recipe.DEPTH,
        base: int = recipe.BASE,
        card: dict[str, Any] | None = None,
    ) -> Model:
        if task not in TASKS:
            raise ModelError(f"task must be one of {TASKS}, got {task!r}")
        if not classes:
            raise ModelError("a model needs at least one class")
        arch = {"in_channels": 3, "out_channels": len(classes), "depth": depth, "base": base}
        net = UNet(3, len(classes), depth=depth, base=base).to(memory_format=torch.channels_last)  # type: ignore[call-overload]  # the stubs omit memory_format
        return cls(net, task, list(classes), arch, dict(card or {}))

    @torch.inference_mode()
    def predict(self, images_bgr: np.ndarray) -> np.ndarray:
        """Per-class probabilities, ``N x C x H x W`` float32 in [0, 1] (``C x H x W`` for one image).

        Pads each side up to the network's multiple with the edge's pixels
        and crops the result back, so any frame size works.
        """
        single = images_bgr.ndim == 3
        x = to_input(images_bgr)
        h, w = x.shape[-2:]
        m = self.net.multiple
        ph, pw = (-h) % m, (-w) % m
        if ph or pw:
            x = F.pad(x, (0, pw, 0, ph), mode="replicate").contiguous(memory_format=torch.channels_last)
        self.net.eval()
        with fast_cpu():
            logits = self.net(x)
        probs = torch.sigmoid(logits.float())[..., :h, :w].numpy()
        return probs[0] if single else probs

    def save(self, path: Path) -> None:
        """Write the model file atomically (a half-written model is never loaded)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        body = {
            "format": FORMAT,
            "v": FORMAT_VERSION,
            "arch": dict(self.arch),
            "task": self.task,
            "classes": list(self.classes),
            "card": self.card,
            "state_dict": {k: v.contiguous() for k, v in self.net.state_dict().items()},
        }
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        torch.save(body, tmp)
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: Path) -> Model:
        path = Path(path)
        try:
            body = torch.load(path, map_location="cpu", weights_only=True)
        except FileNotFoundError:
            raise ModelError(f"{path}: no such model file; train one with 'luvd train DATASET --out {path}'") from None
        except Exception as exc:  # noqa: BLE001 - torch raises many kinds for a file that is not a model
            raise ModelError(f"{path}: not a luvd model file ({type(exc).__name__}: {exc})") from None
        if not isinstance(body, dict) or body.get("format") != FORMAT:
            raise ModelError(f"{path}: not a luvd model file (no format {FORMAT!r})")
        if body.get("v") != FORMAT_VERSION:
            raise ModelError(f"{path}: model format v{body.get('v')}, this luvd reads v{FORMAT_VERSION}; retrain it")
        try:
            arch = {k: int(body["arch"][k]) for k in ("in_channels", "out_channels", "depth", "base")}
            task, classes = body["task"], [str(c) for c in body["classes"]]
            model = cls.new(task, classes, depth=arch["depth"], base=arch["base"], card=body.get("card") or {})
            model.net.load_state_dict(body["state_dict"])
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise ModelError(f"{path}: damaged model file ({type(exc).__name__}: {exc})") from None
        if arch["out_channels"] != len(classes):
            raise ModelError(f"{path}: {arch['out_channels']} outputs for {len(classes)} classes")
        model.net.eval()
        return model
