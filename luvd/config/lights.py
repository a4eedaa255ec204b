"""Lamp plugs: which plug switches which lamps, and how to talk to it."""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, field_validator, model_validator
from pydantic_core import PydanticCustomError

from luvd.config.base import Section, invalid

#: The transports each protocol family comes with, the first its default.
ENCRYPTIONS: dict[str, tuple[str, ...]] = {"iot": ("xor", "klap"), "smart": ("klap", "aes")}


class LightConfig(Section):
    """One smart plug. ``role`` says which lighting it belongs to.

    ``protocol`` is the plug's family in python-kasa's terms: ``iot`` for the
    legacy Kasa plugs (HS100/103/105/110, KP100/105/115, EP10), ``smart`` for
    Tapo plugs (P100, P110, P115) and newer Kasa ones (KP125M, EP25 v2).
    ``luvd plugs discover`` tells which a plug speaks. ``outlet`` picks one
    socket of a legacy power strip (HS300, KP303, KP400), by index from 0 as
    python-kasa counts them, or by the socket's name in the Kasa app: the
    strip itself would switch every socket at once.
    """

    role: Literal["uv", "white"]
    driver: Literal["kasa"] = "kasa"
    protocol: Literal["iot", "smart"] = "iot"
    host: str
    #: Unset: 9999 for IOT over XOR, 80 for everything over HTTP (KLAP, AES).
    port: int = Field(default=9999, ge=1, le=65535)
    #: Per-call budget. python-kasa retries internally, so luvd also puts an
    #: outer asyncio timeout around every call (see luvd.lights.kasa).
    timeout_s: float = Field(default=0.5, gt=0, le=10)
    #: Unset: ``xor`` for IOT, ``klap`` for SMART.
    encryption: Literal["xor", "klap", "aes"] = "xor"
    #: The login version of KLAP and AES: 1 on IOT firmware, 2 on SMART (the defaults).
    login_version: int | None = Field(default=None, ge=1, le=2)
    username: str | None = None
    password: str | None = None
    #: Where the password is instead, so that it stays out of the rig file.
    password_env: str | None = None
    password_file: str | None = None
    outlet: int | str | None = None

    @field_validator("outlet", mode="before")
    @classmethod
    def _outlet(cls, value: Any) -> Any:
        if value is None or (type(value) is int and 0 <= value <= 63) or (type(value) is str and 0 < len(value) <= 64):
            return value
        raise PydanticCustomError(
            "outlet",
            'a strip\'s socket: its index from 0 (outlet = 1) or its name in the Kasa app (outlet = "UV lamps")',
        )

    @model_validator(mode="before")
    @classmethod
    def _defaults(cls, data: Any) -> Any:
        """The encryption and port a plug of this protocol has when the file does not say."""
        if not isinstance(data, dict) or data.get("protocol", "iot") not in ENCRYPTIONS:
            return data
        encryption = data.get("encryption") or ENCRYPTIONS[data.get("protocol", "iot")][0]
        return {**data, "encryption": encryption, "port": data.get("port", 9999 if encryption == "xor" else 80)}

    @model_validator(mode="after")
    def _transport(self) -> LightConfig:
        allowed = ENCRYPTIONS[self.protocol]
        if self.encryption not in allowed:
            raise invalid(
                "encryption",
                f"{self.encryption!r} is not a transport of {self.protocol.upper()} plugs; use one of {list(allowed)}"
                + (" (or protocol = 'iot' for a legacy plug)" if self.encryption == "xor" else ""),
            )
        if self.outlet is not None and self.protocol != "iot":
            raise invalid(
                "outlet",
                "sockets of SMART strips (P300, EP40M) are not supported yet; remove outlet, or use a single plug",
            )
        given = [k for k in ("password", "password_env", "password_file") if getattr(self, k) is not None]
        if len(given) > 1:
            raise invalid(given[1], f"set one of password, password_env and password_file, not {' and '.join(given)}")
        if (self.username is None) != (not given):
            password = "password" if given in ([], ["password"]) else f"{given[0]}"
            raise invalid("username", f"set both username and {password}, or neither")
        if self.encryption != "xor" and self.username is None:
            if self.protocol == "iot":
                raise invalid("encryption", "'klap' needs username and password; use 'xor' for legacy plugs")
            raise invalid(
                "username", f"SMART plugs need the plug's account over {self.encryption}: username and password"
            )
        return self

    @property
    def login(self) -> int:
        """The login version in use (KLAP's and AES's): 2 on SMART firmware, 1 on IOT, unless set."""
        return self.login_version or (2 if self.protocol == "smart" else 1)

    def secret(self) -> str | None:
        """The password, read now from where the config says: a light's credentials never sit in a log or a dump.

        Raises ``ValueError`` naming the key and the fix when it cannot be read.
        """
        if self.password is not None or (self.password_env is None and self.password_file is None):
            return self.password
        if self.password_env is not None:
            value = os.environ.get(self.password_env)
            if value is None:
                raise ValueError(f"password_env: the environment variable {self.password_env} is not set")
            return value
        assert self.password_file is not None
        path = Path(self.password_file)
        try:
            mode = path.stat().st_mode
            if mode & (stat.S_IRWXG | stat.S_IRWXO):
                raise ValueError(
                    f"password_file: {self.password_file} can be read by others (mode {stat.filemode(mode)}); "
                    f"chmod 600 it, owned by the daemon's user"
                )
            return path.read_text().strip()
        except OSError as exc:
            raise ValueError(f"password_file: cannot read {self.password_file}: {exc.strerror}") from None
