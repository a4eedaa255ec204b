"""Lamp plugs: which plug switches which lamps."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from luvd.config.base import Section, invalid


class LightConfig(Section):
    """One smart plug. ``role`` says which lighting it belongs to."""

    role: Literal["uv", "white"]
    driver: Literal["kasa"] = "kasa"
    host: str
    port: int = Field(default=9999, ge=1, le=65535)
    #: Per-call budget. python-kasa retries internally, so luvd also puts an
    #: outer asyncio timeout around every call (see luvd.lights.kasa).
    timeout_s: float = Field(default=0.5, gt=0, le=10)
    #: ``xor`` is the legacy IOT protocol; ``klap`` is newer firmware that
    #: needs credentials.
    encryption: Literal["xor", "klap"] = "xor"
    username: str | None = None
    password: str | None = None

    @model_validator(mode="after")
    def _credentials_pair(self) -> LightConfig:
        if (self.username is None) != (self.password is None):
            raise invalid("username", "set both username and password, or neither")
        if self.encryption == "klap" and self.username is None:
            raise invalid("encryption", "'klap' needs username and password; use 'xor' for legacy plugs")
        return self
