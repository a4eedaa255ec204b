"""Ground truth for published pairs: what the lamps really did.

The daemon verifies pairs from their pixels. On the simulated rig we can
also check them against the lamp files, which record when each relay
really flipped: a std frame must have been exposed under full white light
and no UV, and every UV frame under full UV and no white. The demo and the
benchmark count pairs that fail this as ``unverified_published``; it must
be zero.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from luvd.config import RigConfig
from luvd.protocol import PairMessage
from luvd.sim.world import LampReader, light_lamp

#: A frame counts as lit by a lamp above this mean output, and as unlit below 1 - this.
LIT = 0.95


@dataclass
class AuditResult:
    pair_id: str
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


class LightingAudit:
    """Checks pairs against the simulated lamps' real switching history."""

    def __init__(self, cfg: RigConfig, world_dir: Path) -> None:
        self.cfg = cfg
        self.readers = {
            role: [LampReader(light_lamp(world_dir, light)) for light in cfg.lights_with_role(role).values()]
            for role in ("uv", "white")
        }
        self.offset = time.time() - time.monotonic()
        self.checked = 0
        self.failed: list[AuditResult] = []

    def _mean(self, role: str, start: float, end: float) -> float:
        readers = self.readers[role]
        return sum(r.state().mean_output(start, end) for r in readers) / max(1, len(readers))

    def check(self, pair: PairMessage) -> AuditResult:
        result = AuditResult(pair.pair_id)
        for name, shot in pair.cameras.items():
            cam = self.cfg.cameras[name]
            period = 1.0 / cam.fps
            frames = [("std", shot.t_std, shot.std_exposure, "white")]
            frames += [(f"uv[{i}]", t, e, "uv") for i, (t, e) in enumerate(zip(shot.t_uv, shot.uv_exposures))]
            for label, t_unix, exposure, lighting in frames:
                start = t_unix - self.offset
                end = start + period * min(exposure, 100.0) / 100.0
                white, uv = self._mean("white", start, end), self._mean("uv", start, end)
                want, other = (white, uv) if lighting == "white" else (uv, white)
                if want < LIT or other > 1.0 - LIT:
                    result.problems.append(f"{name} {label}: white {white:.2f}, uv {uv:.2f} during the exposure")
        self.checked += 1
        if not result.ok:
            self.failed.append(result)
        return result
