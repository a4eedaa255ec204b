"""The lamp audit must catch a pair whose frames were not lit as claimed."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from luvd import protocol
from luvd.config import load_rig
from luvd.sim.audit import LightingAudit
from luvd.sim.world import LampWriter, lamp_file


def _pair(t_std: float, t_uv: list[float]) -> protocol.PairMessage:
    image = np.zeros((8, 8, 3), np.uint8)
    shot = protocol.CameraShot(
        std=image,
        t_std=t_std,
        std_exposure=100.0,
        std_gain=20.0,
        uv=[image] * len(t_uv),
        uv_exposures=[100.0] * len(t_uv),
        uv_gain=20.0,
        t_uv=t_uv,
        verify={"white_ratio": 1.0, "uv_ratio": 0.1, "motion": 0.0},
    )
    return protocol.PairMessage(
        pair_id="0" * 32,
        seq=1,
        rig="sim",
        robot="r",
        request_id="q",
        t_request=t_std,
        t_published=t_std,
        lights={"uv": {"role": "uv"}, "white": {"role": "white"}},
        cameras={"cam0": shot},
    )


def test_audit_passes_true_lighting_and_catches_overlap(tmp_path: Path) -> None:
    cfg = load_rig()
    uv = LampWriter(lamp_file(tmp_path, cfg.lights["uv"].host, cfg.lights["uv"].port), ramp_s=0.0)
    white = LampWriter(lamp_file(tmp_path, cfg.lights["white"].host, cfg.lights["white"].port), ramp_s=0.0)
    t0 = time.monotonic() - 10.0
    white.record(t0, True)
    white.record(t0 + 1.0, False)
    uv.record(t0 + 1.0, True)
    uv.record(t0 + 2.0, False)
    audit = LightingAudit(cfg, tmp_path)
    unix = audit.offset
    period = 1 / cfg.cameras["cam0"].fps

    good = audit.check(_pair(t0 + 0.5 + unix, [t0 + 1.2 + unix, t0 + 1.5 + unix]))
    assert good.ok, good.problems

    # A std frame exposed across the switch, and a UV frame after UV went off.
    bad = audit.check(_pair(t0 + 1.0 - period / 2 + unix, [t0 + 2.1 + unix]))
    assert not bad.ok
    assert any("std" in p for p in bad.problems) and any("uv[0]" in p for p in bad.problems)
    assert audit.checked == 2 and len(audit.failed) == 1
