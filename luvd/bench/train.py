"""``luvd bench train``: seconds per training step of the U-Net, bf16 against fp32, in one run.

- ``s_per_step`` / ``imgs_per_s``: one AdamW step (forward, BCE + Dice,
  backward, update) of a U-Net of base 16 and depth 4 on a batch of 8
  synthetic 256x256 crops, ``channels_last`` with bf16 autocast, as
  ``luvd train`` runs it; median over timed steps after warm-up steps
  (oneDNN picks and caches its kernels on the first ones).
- ``fp32_s_per_step`` / ``fp32_imgs_per_s``: the same in plain fp32
  (still ``channels_last``), the reference; ``speedup_bf16`` = fp32 / bf16.
  The two alternate in two rounds of blocks of steps (bf16, fp32, bf16,
  fp32), each block after a warm-up step, so both see the same load on a
  shared machine. Not step by step: alternating single steps makes the
  bf16 steps about twice as slow here (each mode's buffers and cached
  kernels displace the other's), which no real run sees.

Synthetic data because the figure is the network's cost, not the disk's;
the dataset side is cheap next to it (a PNG decode and one warp per crop).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from rich.console import Console

from luvd.bench.report import report
from luvd.learn.losses import bce_dice_loss
from luvd.learn.model import Model, bf16_supported, fast_cpu

#: The reference step of the original recipe: a batch of 8 at 256² with bf16 and
#: channels_last, on a CPU with AMX (JSON field ``reference.facts_s_per_step``).
REFERENCE_S_PER_STEP = 0.42


def make_step(
    *, batch: int, size: int, base: int, depth: int, classes: int, bf16: bool, seed: int = 0
) -> Callable[[], float]:
    """One training step of a fresh model on fixed synthetic data, as a callable returning the loss."""
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    model = Model.new("seg", [f"c{i}" for i in range(classes)], depth=depth, base=base)
    net = model.net.train()
    x = (torch.rand(batch, 3, size, size, generator=gen) - 0.5).contiguous(memory_format=torch.channels_last)
    y = (torch.rand(batch, classes, size, size, generator=gen) > 0.9).float()
    opt = torch.optim.AdamW(net.parameters(), lr=1e-3)

    def step() -> float:
        with fast_cpu(bf16):
            logits = net(x)
        loss = bce_dice_loss(logits, y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        return float(loss.detach())

    return step


def measure(
    *,
    batch: int = 8,
    size: int = 256,
    base: int = 16,
    depth: int = 4,
    classes: int = 3,
    steps: int = 5,
    warmup: int = 2,
) -> dict[str, Any]:
    """Median seconds per step over ``steps`` timed steps each, bf16 (when the CPU has it) and fp32, after ``warmup``."""
    runs = {
        "bf16": make_step(batch=batch, size=size, base=base, depth=depth, classes=classes, bf16=True),
        "fp32": make_step(batch=batch, size=size, base=base, depth=depth, classes=classes, bf16=False),
    }
    times: dict[str, list[float]] = {k: [] for k in runs}
    rounds = 2 if steps >= 2 else 1
    for r in range(rounds):
        for name, step in runs.items():
            for _ in range(warmup if r == 0 else 1):
                step()  # re-warm after the other mode ran: its buffers displaced this one's
            for _ in range(steps // rounds + (steps % rounds if r == rounds - 1 else 0)):
                t0 = time.perf_counter()
                step()
                times[name].append(time.perf_counter() - t0)
    bf, fp = statistics.median(times["bf16"]), statistics.median(times["fp32"])
    params = sum(p.numel() for p in Model.new("seg", ["c"] * classes, depth=depth, base=base).net.parameters())
    return {
        "s_per_step": round(bf, 4),
        "imgs_per_s": round(batch / bf, 2),
        "fp32_s_per_step": round(fp, 4),
        "fp32_imgs_per_s": round(batch / fp, 2),
        "speedup_bf16": round(fp / bf, 2),
        "bf16_active": bf16_supported(),
        "settings": {
            "batch": batch,
            "size": size,
            "base": base,
            "depth": depth,
            "classes": classes,
            "params": params,
            "steps": steps,
            "warmup": warmup,
            "channels_last": True,
            "optimizer": "AdamW",
            "loss": "bce+dice",
        },
    }


def machine() -> dict[str, Any]:
    """What the figures depend on: the CPU's vector extension, threads, versions."""
    return {
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "bf16_supported": bf16_supported(),
        "threads": torch.get_num_threads(),
        "cpus": os.cpu_count(),
        "processor": platform.processor() or platform.machine(),
        "torch": str(torch.__version__),
        "python": platform.python_version(),
    }


def run_train_bench(
    *,
    as_json: bool,
    out: Path,
    steps: int = 5,
    warmup: int = 2,
    batch: int = 8,
    size: int = 256,
    base: int = 16,
    depth: int = 4,
) -> int:
    """The command: measure, print, write ``out``. The keyword sizes exist for quick runs (tests)."""
    console = Console(stderr=as_json)
    threads_before = torch.get_num_threads()
    torch.set_num_threads(os.cpu_count() or 1)
    try:
        info = machine()
        console.print(
            f"U-Net base {base} depth {depth}, batch {batch} at {size}x{size}, {info['threads']} threads,"
            f" CPU {info['cpu_capability']} (bf16 {'on' if info['bf16_supported'] else 'unavailable: both runs fp32'}) ..."
        )
        figures = measure(batch=batch, size=size, base=base, depth=depth, steps=steps, warmup=warmup)
    finally:
        torch.set_num_threads(threads_before)
    result = {**figures, "machine": info, "reference": {"facts_s_per_step": REFERENCE_S_PER_STEP}}
    if (batch, size, base, depth) == (8, 256, 16, 4):
        result["targets"] = {
            f"s_per_step <= 1.25 x {REFERENCE_S_PER_STEP}": figures["s_per_step"] <= 1.25 * REFERENCE_S_PER_STEP
        }
    return report(
        result,
        out=out,
        as_json=as_json,
        figures={
            key: figures[key]
            for key in ("s_per_step", "imgs_per_s", "fp32_s_per_step", "fp32_imgs_per_s", "speedup_bf16")
        },
        console=console,
    )


async def run_bench(args: argparse.Namespace) -> int:
    """``luvd bench train``, as parsed in :mod:`luvd.cli` (which must not import torch)."""
    return run_train_bench(as_json=args.json, out=args.out)
