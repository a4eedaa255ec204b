"""Start-up calibration: what each camera sees under white, dark and UV, at every exposure.

The cycle verifies its frames against these levels and ratios. They describe
the sensor and the lamps, not the scene, so they hold when the robots
change what is on the table. UV is on for a few hundred milliseconds here,
within ``max_uv_s``.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Sequence
from dataclasses import dataclass

from luvd.capture.lighting import LightController
from luvd.capture.photometry import ratio
from luvd.capture.settling import Settling
from luvd.config.capture import VerifyConfig

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Calibration:
    """What one camera sees under each lighting, measured at start-up.

    Levels are thumbnail means at the std settings. Gains are brightness
    ratios to those settings, per UV exposure; they describe the sensor, not
    the scene, so they hold when the robots change what is on the table.
    """

    white: float
    dark: float
    uv: float
    white_gain: tuple[float, ...]  # under white: level at uv exposure i / level at std
    uv_gain: tuple[float, ...]  # under UV: level at uv exposure i / level at uv exposure 0
    uv_std_gain: float  # under UV: level at std settings / level at uv exposure 0
    delay_frames: int


async def measure(
    lights: LightController, settling: Settling, names: Sequence[str], timeout: float
) -> tuple[dict[str, Calibration], float]:
    """Every camera of ``names`` calibrated, and the longest light-command latency seen.

    The lights are left as the last step left them: the caller makes them safe.
    """
    latency = 0.0
    # Frames from before a switch agree with each other too, and a
    # relay may take many frames to act. So when white was off, the
    # white level must differ from what the camera saw before it,
    # measured at the same settings.
    before = await asyncio.gather(*(settling.settle_at(n, settling.std(n), 0.0, timeout) for n in names))
    was_white = await lights.white_is_on()
    t = await lights.to_white()
    std_looks = await asyncio.gather(
        *(
            settling.settle_at(n, settling.std(n), t, timeout, unlike=None if was_white else before[k])
            for k, n in enumerate(names)
        )
    )
    white_gain: dict[str, list[float]] = {n: [] for n in names}
    delay: dict[str, int] = {}
    for i in range(settling.max_exposures(names)):
        # From the std frame on, not from the switch: a setting the
        # camera already has is "settled" by any two agreeing frames.
        looks = await asyncio.gather(
            *(
                settling.settle_at(n, settling.uv_setting(n, i), std_looks[k].t_start, timeout, learn=delay)
                for k, n in enumerate(names)
                if i < len(settling.uv_settings(n))
            )
        )
        for n, lk in zip([n for n in names if i < len(settling.uv_settings(n))], looks):
            white_gain[n].append(ratio(std_looks[names.index(n)], lk))
    # A relay closes tens of milliseconds after its command, so the
    # first frames after it can still agree on the old light: each
    # level must differ from the one before the switch.
    t = await lights.to_off()
    dark = await asyncio.gather(
        *(settling.settle_at(n, settling.std(n), t, timeout, unlike=std_looks[k]) for k, n in enumerate(names))
    )
    latency = max([latency, *(lk.t_start - t for lk in dark)])
    t = await lights.to_uv()
    uv0 = await asyncio.gather(
        *(settling.settle_at(n, settling.uv_setting(n, 0), t, timeout, unlike=dark[k]) for k, n in enumerate(names))
    )
    latency = max([latency, *(lk.t_start - t for lk in uv0)])
    uv_gain: dict[str, list[float]] = {n: [1.0] for n in names}
    for i in range(1, settling.max_exposures(names)):
        has = [n for n in names if i < len(settling.uv_settings(n))]
        looks = await asyncio.gather(
            *(settling.settle_at(n, settling.uv_setting(n, i), uv0[names.index(n)].t_start, timeout) for n in has)
        )
        for n, lk in zip(has, looks):
            uv_gain[n].append(ratio(uv0[names.index(n)], lk))
    uv_std = await asyncio.gather(
        *(settling.settle_at(n, settling.std(n), uv0[k].t_start, timeout) for k, n in enumerate(names))
    )
    out: dict[str, Calibration] = {}
    for k, n in enumerate(names):
        out[n] = Calibration(
            white=std_looks[k].level,
            dark=dark[k].level,
            uv=uv0[k].level,
            white_gain=tuple(white_gain[n]),
            uv_gain=tuple(uv_gain[n]),
            uv_std_gain=ratio(uv0[k], uv_std[k]),
            delay_frames=delay.get(n, settling.feeds[n].delay_frames),
        )
    return out, latency


def report(name: str, cal: Calibration, verify: VerifyConfig) -> None:
    """Log what was measured, and warn when the levels say a plug is not doing its job."""
    log.info(
        "camera %r calibrated: white %.1f, UV %.1f, dark %.1f, exposure delay %d frames",
        name,
        cal.white,
        cal.uv,
        cal.dark,
        cal.delay_frames,
    )
    if cal.uv >= verify.uv_max_white_ratio * cal.white * cal.white_gain[0]:
        log.warning("camera %r: UV frames are nearly as bright as white ones; check the white plug", name)
    if cal.uv < verify.uv_min_dark_ratio * cal.dark * cal.white_gain[0]:
        log.warning("camera %r: UV frames are barely brighter than darkness; check the UV plug", name)
