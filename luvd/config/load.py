"""Reading rig files and turning validation failures into fixable messages."""

from __future__ import annotations

import tomllib
import typing
import warnings
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from luvd.config.base import NAME_PATTERN, MovedKey
from luvd.config.rig import RigConfig
from luvd.errors import ConfigError

M = TypeVar("M", bound=BaseModel)

#: The simulated rig shipped inside the package, used when no file is given.
EMBEDDED_SIM = Path(__file__).resolve().parent.parent / "rigs" / "sim.toml"


def load_rig(path: str | Path | None = None) -> RigConfig:
    """Load a rig file; ``None`` gives the embedded simulated rig."""
    return load_model(RigConfig, EMBEDDED_SIM if path is None else Path(path))


def load_model(model: type[M], path: Path) -> M:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(str(path), [("(file)", "no such file; pass --config with a rig TOML file")]) from None
    except OSError as exc:
        raise ConfigError(str(path), [("(file)", f"cannot read it: {exc.strerror}")]) from None
    except UnicodeDecodeError as exc:
        raise ConfigError(
            str(path), [("(file)", f"not UTF-8 text (byte {exc.start}); TOML files must be UTF-8")]
        ) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(path), [("(syntax)", f"not valid TOML: {exc}")]) from None
    return validate(model, data, str(path))


def validate(model: type[M], data: dict[str, Any], source: str) -> M:
    """Validate ``data`` against ``model``, reporting every problem at once, and every renamed key with its file."""
    try:
        with warnings.catch_warnings(record=True) as seen:
            warnings.simplefilter("always", MovedKey)
            cfg = model.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(source, [_describe(model, err) for err in exc.errors()]) from None
    for w in seen:
        if isinstance(w.message, MovedKey):
            warnings.warn(MovedKey(w.message.old, w.message.new, source), stacklevel=3)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return cfg


def _describe(model: type[BaseModel], err: Any) -> tuple[str, str]:
    raw_loc = list(err["loc"])
    # A bad name in a named table ([lights."my lamp"]) is reported by pydantic
    # at a pseudo-location "[key]" under the name; the name itself is the key.
    if raw_loc and raw_loc[-1] == "[key]":
        raw_loc = raw_loc[:-1]
    loc = [str(part) for part in raw_loc]
    ctx = err.get("ctx") or {}
    if err["type"] == "luvd_config":
        loc = [*loc, ctx["key"]] if loc else [ctx["key"]]
        return ".".join(loc), err["msg"]
    key = ".".join(loc) or "(top level)"
    kind = err["type"]
    if kind == "extra_forbidden":
        parent = _model_at(model, loc[:-1])
        valid = ", ".join(sorted(parent.model_fields)) if parent else "see the configuration reference"
        return key, f"unknown key; valid keys here are: {valid}"
    if kind == "missing":
        if raw_loc and isinstance(raw_loc[-1], int):
            return (
                key,
                f"too few items (got {err.get('input')!r}); this one, item {raw_loc[-1]} counting from 0, is missing",
            )
        return key, "required key is missing"
    if kind == "string_pattern_mismatch" and ctx.get("pattern") == NAME_PATTERN:
        return key, (
            f"{err.get('input')!r} is not a valid name: use 1 to 64 letters, digits, '_' or '-' "
            "(no spaces, dots or slashes: names become parts of Zenoh key expressions)"
        )
    if kind == "model_type":
        return key, f"expected a table, i.e. a [{key}] section (got {err.get('input')!r})"
    if kind == "dict_type":
        return key, f"expected a table of named entries, i.e. [{key}.NAME] sections (got {err.get('input')!r})"
    return key, f"{err['msg']} (got {err.get('input')!r})"


def _model_at(model: type[BaseModel], loc: list[str]) -> type[BaseModel] | None:
    """The model class a location points into, through nested sections and named tables."""
    current: Any = model
    for part in loc:
        if isinstance(current, _NamedTables):
            current = current.value
        elif isinstance(current, type) and issubclass(current, BaseModel) and part in current.model_fields:
            current = _section_type(current.model_fields[part].annotation)
        else:
            return None
    return current if isinstance(current, type) and issubclass(current, BaseModel) else None


def _section_type(annotation: Any) -> Any:
    origin = typing.get_origin(annotation)
    if origin is None:
        return annotation
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    if origin is dict:
        return _NamedTables(args[1])
    return next((a for a in args if isinstance(a, type) and issubclass(a, BaseModel)), None)


class _NamedTables:
    """A ``dict[name, Model]`` section met while walking a location."""

    def __init__(self, value: Any) -> None:
        self.value = value
