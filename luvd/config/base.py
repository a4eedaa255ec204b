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


class MovedKey(FutureWarning):
    """A key read under its old name; the loader names the file and the table it was in.

    A ``FutureWarning``, so that it shows by default: the person who should
    see it is the one running the daemon, not a developer with warnings on.
    """

    def __init__(self, old: str, new: str, source: str = "") -> None:
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{old} is read as {new}; rename it, the old key will stop being read")
        self.old = old
        self.new = new
