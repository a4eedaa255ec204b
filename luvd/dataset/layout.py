"""Where every file of a dataset lives, and what it is called (docs/dataset.md).

One module decides every name, so that the writer, the reader and
``luvd dataset info`` cannot disagree. The rules that make the names safe:

* Robot, camera and class names are protocol names, ``[A-Za-z0-9_-]{1,64}``:
  they never hold ``.`` or ``/``. Files of a pair are therefore named
  ``<camera>.<what>.png`` with ``.`` as separator, and can never collide
  with each other nor with ``pair.json`` / ``labels.json``.
* All files of a pair sit in one directory, so committing a record costs one
  directory fsync.
* Temporary files start with :data:`TEMP_PREFIX`; no committed file does,
  so anything with that prefix is debris of an interrupted write.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import PurePosixPath
from typing import Final

FORMAT: Final = "luvd-dataset"
FORMAT_VERSION: Final = 2
#: Versions this luvd reads and resumes (1: SHA-256 file digests; 2: BLAKE3).
READ_VERSIONS: Final = (1, 2)

#: The marker that makes a directory a dataset (format and version).
MARKER: Final = "dataset.json"
#: The append-only index: one JSON line per committed record.
INDEX: Final = "index.jsonl"
#: The writer's lock file (an exclusive ``flock`` while a writer is open).
LOCK: Final = ".lock"
#: Where the pair directories are: ``pairs/<robot>/<seq>-<pair_id>/``.
PAIRS: Final = "pairs"

PAIR_JSON: Final = "pair.json"
LABELS_JSON: Final = "labels.json"
TEMP_PREFIX: Final = ".tmp-"

#: Record kinds in the index.
KIND_PAIR: Final = "pair"
KIND_LABELS: Final = "labels"
KINDS: Final = (KIND_PAIR, KIND_LABELS)


@dataclass(frozen=True, slots=True)
class Placed:
    """What names a record and where it lives, before it is written (a draft) and after (an index line)."""

    kind: str
    pair_id: str
    seq: int
    robot: str
    rig: str
    t: float
    dir: str


def pair_dir(robot: str, seq: int, pair_id: str) -> str:
    """The directory of one pair, relative to the dataset root.

    ``seq`` comes first, zero-padded, so a listing sorts in capture order;
    the pair id makes the name unique even if a daemon's sequence numbers
    restart.
    """
    return f"{PAIRS}/{robot}/{seq:08d}-{pair_id}"


def std_name(camera: str) -> str:
    return f"{camera}.std.png"


def uv_name(camera: str, index: int) -> str:
    """The UV image of exposure ``index`` (the order of ``uv_exposures``)."""
    return f"{camera}.uv.{index}.png"


def mask_name(camera: str, cls: str) -> str:
    return f"{camera}.mask.{cls}.png"


def join(directory: str, name: str) -> str:
    """A path relative to the root, always with ``/`` (the index is portable)."""
    return str(PurePosixPath(directory) / name)


def is_temp(name: str) -> bool:
    return name.startswith(TEMP_PREFIX)


def is_safe_relative(path: str) -> bool:
    """Whether an index path stays inside the dataset (no absolute path, no ``..``).

    The index is data read from disk: a damaged or hostile line must not make
    the reader or ``info`` open files elsewhere.
    """
    p = PurePosixPath(path)
    return bool(path) and not p.is_absolute() and ".." not in p.parts and p.parts[0] == PAIRS
