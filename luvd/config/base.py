"""Shared pieces of the rig configuration models."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, StringConstraints
from pydantic_core import PydanticCustomError

#: Rig, robot, camera and light names become parts of Zenoh key expressions,
#: so they are restricted to characters that can never form a wildcard or a
#: separator.
NAME_PATTERN = r"^[A-Za-z0-9_-]{1,64}$"

Name = Annotated[str, StringConstraints(pattern=NAME_PATTERN)]


class Section(BaseModel):
    """Base of every config section: unknown keys are errors, not surprises."""

    model_config = ConfigDict(extra="forbid", frozen=True)


def invalid(key: str, message: str) -> PydanticCustomError:
    """An error for a cross-field check, tagged with the key to blame.

    Model validators see the whole section, so pydantic would report the
    section itself; the loader joins ``key`` onto the location instead.
    """
    return PydanticCustomError("luvd_config", message, {"key": key})
