"""The append-only index: one JSON line per committed record.

The index is the dataset's single source of truth: a file that no index
line names does not exist for the reader, and a line is appended only after
every file it names is committed. Reading is tolerant in exactly the ways a
crash can require: an unterminated last line is a write that never
finished (ignored, and cut off by the next writer), while a complete line
that does not parse is damage, reported with its line number.

Within one kind (``pair`` or ``labels``) the *last* record of a pair id
wins: a writer appends a second one only when the first was found bad.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

from luvd.dataset.digest import ALGORITHMS, BLAKE3, HEX_LENGTH
from luvd.dataset.layout import INDEX, KINDS, Placed, is_safe_relative

INDEX_VERSION: Final = 1


@dataclass(frozen=True, slots=True)
class FileEntry:
    """One committed file: its path relative to the root, its size and digest.

    On the index line only the file's ``name`` within the record's ``dir`` is
    written, which keeps lines short, and the digest under its algorithm's
    name (``"blake3"``, or ``"sha256"`` in format-1 datasets).
    """

    path: str
    size: int
    digest: str
    algorithm: str = BLAKE3

    @property
    def name(self) -> str:
        return self.path.rsplit("/", 1)[-1]

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "size": self.size, self.algorithm: self.digest}


@dataclass(frozen=True, slots=True)
class Record(Placed):
    """One index line: a committed pair or a committed set of labels.

    ``t`` is ``t_published`` for a pair and ``t_labelled`` for labels, unix
    seconds. ``line`` is the 1-based line number in the index (0 for a
    record not read from disk).
    """

    files: tuple[FileEntry, ...]
    line: int = 0

    def to_line(self) -> bytes:
        obj = {
            "v": INDEX_VERSION,
            "kind": self.kind,
            "pair_id": self.pair_id,
            "seq": self.seq,
            "robot": self.robot,
            "rig": self.rig,
            "t": self.t,
            "dir": self.dir,
            "files": [f.to_json() for f in self.files],
        }
        return (json.dumps(obj, separators=(",", ":")) + "\n").encode()

    def file(self, name: str) -> FileEntry | None:
        """The entry of the file called ``name`` in this record's directory."""
        for entry in self.files:
            if entry.name == name:
                return entry
        return None


@dataclass(slots=True)
class IndexScan:
    """What reading the index found.

    ``good_size`` is the length in bytes up to the end of the last complete
    line; ``torn_bytes`` what follows it (a write cut short by a crash).
    """

    records: list[Record] = field(default_factory=list)
    bad_lines: list[tuple[int, str]] = field(default_factory=list)
    good_size: int = 0
    torn_bytes: int = 0
    exists: bool = True

    def latest(self, kind: str) -> dict[str, Record]:
        """Pair id -> its last record of ``kind``, in first-appearance order."""
        result: dict[str, Record] = {}
        for record in self.records:
            if record.kind == kind:
                result[record.pair_id] = record
        return result


def read_index(root: Path) -> IndexScan:
    """Parse ``root/index.jsonl``; a missing index reads as empty (``exists`` False)."""
    try:
        data = (root / INDEX).read_bytes()
    except FileNotFoundError:
        return IndexScan(exists=False)
    scan = IndexScan()
    end = data.rfind(b"\n") + 1
    scan.good_size, scan.torn_bytes = end, len(data) - end
    for number, raw in enumerate(data[:end].split(b"\n")[:-1], start=1):
        if not raw.strip():
            continue
        try:
            scan.records.append(parse_record(raw, number))
        except ValueError as exc:
            scan.bad_lines.append((number, str(exc)))
    return scan


def parse_record(raw: bytes, line: int = 0) -> Record:
    """One index line, checked field by field; ``ValueError`` names the defect."""
    try:
        obj = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"not JSON ({exc})") from None
    if type(obj) is not dict:
        raise ValueError("not a JSON object")
    if obj.get("v") != INDEX_VERSION:
        raise ValueError(f"unknown index version v={obj.get('v')!r}; this luvd reads v{INDEX_VERSION}")
    kind = _want(obj, "kind", str)
    if kind not in KINDS:
        raise ValueError(f"unknown record kind {kind!r}")
    t = obj.get("t")
    if isinstance(t, bool) or not isinstance(t, int | float) or not math.isfinite(t):
        raise ValueError(f"field 't' must be a finite number, got {t!r}")
    files = _want(obj, "files", list)
    directory = _want(obj, "dir", str)
    if not is_safe_relative(directory):
        raise ValueError(f"field 'dir' {directory!r} is not a directory inside pairs/ of the dataset")
    return Record(
        kind=kind,
        pair_id=_want(obj, "pair_id", str),
        seq=_want(obj, "seq", int),
        robot=_want(obj, "robot", str),
        rig=_want(obj, "rig", str),
        t=float(t),
        dir=directory,
        files=tuple(_parse_file(directory, item) for item in files),
        line=line,
    )


def _want(obj: dict[str, Any], key: str, kind: type) -> Any:
    value = obj.get(key)
    if type(value) is not kind:
        raise ValueError(f"field {key!r} must be a {kind.__name__}, got {value!r}")
    return value


def _parse_file(directory: str, item: object) -> FileEntry:
    if type(item) is not dict:
        raise ValueError("a 'files' entry must be an object")
    name = _want(item, "name", str)
    if not name or "/" in name or name in (".", ".."):
        raise ValueError(f"file name {name!r} is not a plain file name")
    size = _want(item, "size", int)
    algorithms = [key for key in ALGORITHMS if key in item]
    if len(algorithms) != 1:
        raise ValueError(f"file {name!r} needs exactly one digest, one of {sorted(ALGORITHMS)}")
    algorithm = algorithms[0]
    digest = _want(item, algorithm, str)
    if size < 0 or len(digest) != HEX_LENGTH:
        raise ValueError(f"file {name!r} has a bad size or {algorithm}")
    return FileEntry(path=f"{directory}/{name}", size=size, digest=digest, algorithm=algorithm)
