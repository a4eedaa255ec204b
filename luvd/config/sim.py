"""The simulated rig's shared physical world."""

from __future__ import annotations

from pydantic import Field, model_validator

from .base import Section, invalid


class SimConfig(Section):
    """Settings for the simulated plugs and the world they light.

    ``world_dir`` is where simulated plugs write their lamp state and the
    simulated camera reads it: the stand-in for photons, which cross process
    boundaries without asking the plug's network stack.
    """

    world_dir: str = ""
    #: Range a simulated relay's switching delay is drawn from, [low, high] in ms.
    relay_latency_ms: tuple[float, float] = (40.0, 80.0)
    #: Time for an LED to reach 95 % of its final output.
    led_ramp_ms: float = Field(default=10.0, ge=0, le=1000)

    @model_validator(mode="after")
    def _latency_range(self) -> "SimConfig":
        low, high = self.relay_latency_ms
        if not 0 <= low <= high:
            raise invalid("relay_latency_ms", f"needs [low, high] with 0 <= low <= high, got [{low:g}, {high:g}]")
        return self
