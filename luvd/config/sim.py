"""The simulated rig's shared physical world."""

from __future__ import annotations

from pydantic import Field, model_validator

from luvd.config.base import Section, invalid


class SimConfig(Section):
    """Settings for the simulated plugs and the world they light.

    ``world_dir`` is where simulated plugs write their lamp state and the
    simulated camera reads it: the stand-in for photons, which cross process
    boundaries without asking the plug's network stack.
    """

    world_dir: str = ""
    #: Range a simulated relay's switching delay is drawn from, [low, high] in ms.
    relay_latency_ms: tuple[float, float] = (40.0, 80.0)
    #: The UV plugs' range, when they are a slower or faster model than the
    #: white ones; unset, they share ``relay_latency_ms``.
    uv_relay_latency_ms: tuple[float, float] | None = None
    #: Time for an LED to reach 95 % of its final output.
    led_ramp_ms: float = Field(default=10.0, ge=0, le=1000)

    @model_validator(mode="after")
    def _latency_range(self) -> SimConfig:
        for key in ("relay_latency_ms", "uv_relay_latency_ms"):
            value = getattr(self, key)
            if value is not None and not 0 <= value[0] <= value[1]:
                raise invalid(key, f"needs [low, high] with 0 <= low <= high, got [{value[0]:g}, {value[1]:g}]")
        return self

    def latency_s(self, role: str) -> tuple[float, float]:
        """The relay latency range for a light of this role, in seconds."""
        ms = (
            self.uv_relay_latency_ms if role == "uv" and self.uv_relay_latency_ms is not None else self.relay_latency_ms
        )
        return (ms[0] / 1000.0, ms[1] / 1000.0)
