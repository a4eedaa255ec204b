"""The calibrated thresholds written into a rig file in place, with tomlkit.

A rig file is hand-written and commented: only the calibrated classes'
rules and the camera's leak model may change, and the result must still
load as the same rig.
"""

from __future__ import annotations

import os
import tempfile
import tomllib
from pathlib import Path
from typing import Any

import tomlkit
from tomlkit.exceptions import TOMLKitError
from tomlkit.items import Table

from luvd.config import LabelClass, LabelConfig, RigConfig, validate
from luvd.labelling.calibrate.errors import CalibrationError
from luvd.labelling.calibrate.thresholds import Calibration, ClassPick

__all__ = ["labels_section", "update_rig_text", "write_labels"]


def _range_line(pick: ClassPick) -> str:
    """``ranges = [{ h = [..], s = [..], v = [..] }]`` in the shipped files' style, with a note."""
    lo, hi = pick.h
    hues = ", ".join(str(p.hue) for p in pick.peaks)
    note = f"luvd calibrate: paint at H {hues}" + (", wraps through red" if lo > hi else "")
    return f"ranges = [{{ h = [{lo}, {hi}], s = [{pick.s_floor}, 255], v = [{pick.v_floor}, 255] }}]  # {note}"


def _range_item(pick: ClassPick) -> Any:
    return tomlkit.parse(_range_line(pick))["ranges"]


#: The keys a calibration writes into a class's table, besides ``ranges``.
_PICKED = ("cut", "peak_v", "peak_radius_px", "glow", "on")


def _new_class_table(cfg: LabelClass, pick: ClassPick) -> Table:
    """A whole class table, for a class the file does not have yet: nothing of it may be lost.

    Written as text and parsed, so it reads like the hand-written tables
    (inline tables with spaces, a blank line after it).
    """
    lines = ["[new]"]
    for key, value in cfg.model_dump(mode="json", exclude_defaults=True).items():
        if key == "ranges":
            lines.append(_range_line(pick))
        elif isinstance(value, dict):
            pairs = ", ".join(f"{k} = {tomlkit.item(v).as_string()}" for k, v in value.items())
            lines.append(f"{key} = {{ {pairs} }}")
        else:
            lines.append(f"{key} = {tomlkit.item(value).as_string()}")
    table: Table = tomlkit.parse("\n".join(lines) + "\n\n")["new"]
    return table


def update_rig_text(text: str, cal: Calibration, source: str = "<rig>") -> str:
    """``text`` (a rig file) with the calibrated classes' ranges replaced in place.

    Everything else stays as written, comments included: the file is edited
    with tomlkit, only ``ranges`` (and stale ``min_s``/``min_v``) of the
    calibrated classes change, and classes the file lacks are appended whole.
    The result is validated as a whole rig, and its calibrated classes must
    read back as the calibration made them, before it is returned.
    """
    try:
        doc = tomlkit.parse(text)
    except TOMLKitError as exc:
        raise CalibrationError(f"{source}: not valid TOML: {exc}") from None
    labels = doc.get("labels")
    if labels is None:
        labels = tomlkit.table()
        if not text.endswith("\n\n"):
            doc.add(tomlkit.nl())
        doc.add(tomlkit.comment("Colour rules, picked by luvd calibrate (OpenCV HSV: H 0-180, S and V 0-255)."))
        doc["labels"] = labels
    classes = labels.get("classes")
    if classes is None:
        classes = tomlkit.table(is_super_table=True)
        labels["classes"] = classes
    for name, pick in cal.picks.items():
        table = classes.get(name)
        picked = cal.labels.classes[name]
        if table is None:
            classes[name] = _new_class_table(picked, pick)
            continue
        for stale in ("min_s", "min_v"):
            if stale in table:
                del table[stale]
        table["ranges"] = _range_item(pick)
        for key in _PICKED:
            value = getattr(picked, key)
            if value is None:
                if key in table:
                    del table[key]
            else:
                table[key] = list(value) if isinstance(value, tuple) else value
    leak = labels.get("leak")
    if leak is None:
        leak = tomlkit.table(is_super_table=True)
        labels["leak"] = leak
    model = tomlkit.table()
    model.add(tomlkit.comment("luvd calibrate: what inert surfaces show under UV, per std level (B, G, R)"))
    model["ratio"] = list(cal.leak.ratio)
    leak[cal.camera] = model
    new = tomlkit.dumps(doc)
    parsed = tomllib.loads(new)
    got = (
        validate(RigConfig, parsed, source).labels
        if "rig" in parsed
        else validate(LabelConfig, parsed["labels"], source)
    )
    for name in cal.picks:
        if got.classes[name] != cal.labels.classes[name]:
            raise CalibrationError(
                f"{source}: [labels.classes.{name}] differs from the config the calibration started from; "
                "calibrate with this file as --config"
            )
    return new


def labels_section(text: str, cal: Calibration) -> str:
    """The ``[labels]`` section the calibration would write into the rig file ``text`` (or a new one: ""), as TOML."""
    doc = tomlkit.parse(update_rig_text(text, cal))
    out = tomlkit.document()
    out["labels"] = doc["labels"]
    return tomlkit.dumps(out)


def write_labels(path: Path, cal: Calibration) -> Path:
    """Rewrite the rig file at ``path`` (through symlinks) with the calibrated ranges, atomically."""
    target = path.resolve()
    try:
        text = target.read_text(encoding="utf-8")
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot read it: {exc.strerror}") from None
    new = update_rig_text(text, cal, str(path))
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", dir=target.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(new)
        os.replace(tmp, target)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise CalibrationError(f"{path}: cannot write it: {exc.strerror}") from None
    return target
