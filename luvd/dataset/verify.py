"""Checks that a record's files are what its index line says they are.

Two depths, for two costs. :func:`check_sizes` stats each file (the writer
on open, the reader on open: cheap enough for tens of thousands of pairs)
and catches what a crash or a careless ``rm`` can do: a missing or short
file. :func:`check_contents` (``luvd dataset info``) also hashes every file
and decodes every PNG and JSON, which catches bit rot and edits.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from luvd.dataset.digest import hex_digest
from luvd.dataset.index import FileEntry, Record


@dataclass(frozen=True, slots=True)
class Problem:
    """One bad file of a record: its path (relative to the root) and what is wrong."""

    path: str
    problem: str
    line: int = 0

    def to_json(self) -> dict[str, object]:
        return {"path": self.path, "problem": self.problem, "index_line": self.line}


def check_sizes(root: Path, record: Record) -> list[Problem]:
    """Every file of ``record`` exists with the size the index recorded."""
    problems = []
    for entry in record.files:
        problem = _size_problem(root / entry.path, entry)
        if problem:
            problems.append(Problem(entry.path, problem, record.line))
    return problems


def check_contents(root: Path, record: Record) -> list[Problem]:
    """Sizes, SHA-256, and that every PNG and JSON decodes."""
    problems = []
    for entry in record.files:
        problem = _content_problem(root / entry.path, entry)
        if problem:
            problems.append(Problem(entry.path, problem, record.line))
    return problems


def _size_problem(path: Path, entry: FileEntry) -> str | None:
    try:
        size = os.stat(path).st_size
    except FileNotFoundError:
        return "missing"
    except OSError as exc:
        return f"cannot stat ({exc.strerror})"
    if size != entry.size:
        return f"{'short' if size < entry.size else 'long'}: {size} bytes, the index says {entry.size}"
    return None


def _content_problem(path: Path, entry: FileEntry) -> str | None:
    problem = _size_problem(path, entry)
    if problem:
        return problem
    try:
        data = path.read_bytes()
    except OSError as exc:
        return f"cannot read ({exc.strerror})"
    if hex_digest(entry.algorithm, data) != entry.digest:
        return f"{entry.algorithm} differs from the index (the file changed after it was committed)"
    return _decode_problem(path.name, data)


def _decode_problem(name: str, data: bytes) -> str | None:
    if name.endswith(".png"):
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        return None if image is not None else "PNG does not decode"
    if name.endswith(".json"):
        try:
            json.loads(data)
        except ValueError as exc:
            return f"JSON does not parse ({exc})"
    return None
