"""File digests in the dataset index.

Every committed file's digest goes on its index line, so that ``luvd
dataset info`` can tell a file that changed after it was committed. A
storage writer digests every byte it writes, some 200 MB a second when it
catches up, so the algorithm is BLAKE3: as strong as SHA-256 for this and
about four times faster here. Datasets of format version 1 were written
with SHA-256; a writer that resumes one keeps to it, so that the luvd that
created the dataset can still read every line of it.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from typing import Final

import blake3

BLAKE3: Final = "blake3"
SHA256: Final = "sha256"


def _blake3(data: bytes) -> str:
    # One thread: the writer's own threads already keep the cores busy.
    return blake3.blake3(data, max_threads=1).hexdigest()


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


#: Algorithm name (the key on an index line's file entry) -> hex digest of bytes.
ALGORITHMS: Final[dict[str, Callable[[bytes], str]]] = {BLAKE3: _blake3, SHA256: _sha256}
#: Both digests are 32 bytes.
HEX_LENGTH: Final = 64
#: The algorithm a dataset of each format version writes.
BY_FORMAT_VERSION: Final = {1: SHA256, 2: BLAKE3}


def hex_digest(algorithm: str, data: bytes) -> str:
    """``data``'s digest under ``algorithm`` (a key of :data:`ALGORITHMS`), hex."""
    return ALGORITHMS[algorithm](data)
