"""The index: one JSON line per committed record, read back strictly and without trusting its paths."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from luvd.dataset.digest import BLAKE3, SHA256, hex_digest
from luvd.dataset.index import FileEntry, Record, parse_record, read_index
from luvd.dataset.layout import INDEX, KIND_LABELS, KIND_PAIR, pair_dir

DIR = pair_dir("arm-1", 7, "0" * 32)


def _record(kind: str = KIND_PAIR, t: float = 1.5, algorithm: str = BLAKE3) -> Record:
    files = tuple(
        FileEntry(f"{DIR}/{name}", len(name), hex_digest(algorithm, name.encode()), algorithm)
        for name in ("pair.json", "cam0.std.png")
    )
    return Record(kind, "0" * 32, 7, "arm-1", "sim", t, DIR, files)


def _line(**changes: object) -> bytes:
    obj = json.loads(_record().to_line())
    obj.update(changes)
    return json.dumps(obj).encode()


@pytest.mark.parametrize("algorithm", [BLAKE3, SHA256])
def test_a_record_survives_its_own_line(algorithm: str) -> None:
    record = _record(algorithm=algorithm)
    line = record.to_line()
    assert line.endswith(b"\n") and line.count(b"\n") == 1
    back = parse_record(line.rstrip(b"\n"), line=3)
    assert back == dataclasses.replace(record, line=3)
    assert back.file("cam0.std.png") == record.files[1] and back.file("nope.png") is None


@pytest.mark.parametrize(
    ("changes", "reason"),
    [
        ({"v": 2}, "unknown index version"),
        ({"kind": "video"}, "unknown record kind"),
        ({"t": True}, "finite number"),
        ({"t": "1.5"}, "finite number"),
        ({"seq": 7.0}, "field 'seq' must be a int"),
        ({"dir": "/etc"}, "not a directory inside pairs/"),
        ({"dir": "pairs/../../etc"}, "not a directory inside pairs/"),
        ({"files": [{"name": "../x", "size": 1, "blake3": "0" * 64}]}, "not a plain file name"),
        ({"files": [{"name": "x", "size": 1}]}, "needs exactly one digest"),
        ({"files": [{"name": "x", "size": 1, "blake3": "0" * 64, "sha256": "0" * 64}]}, "needs exactly one digest"),
        ({"files": [{"name": "x", "size": -1, "blake3": "0" * 64}]}, "bad size"),
        ({"files": [{"name": "x", "size": 1, "blake3": "00"}]}, "bad size or blake3"),
    ],
)
def test_a_defective_line_is_refused_with_its_defect(changes: dict[str, object], reason: str) -> None:
    with pytest.raises(ValueError, match=reason):
        parse_record(_line(**changes))


def test_json_that_is_not_an_object_is_refused() -> None:
    with pytest.raises(ValueError, match="not a JSON object"):
        parse_record(b"[1, 2]")
    with pytest.raises(ValueError, match="not JSON"):
        parse_record(b"{torn")


def test_reading_keeps_good_lines_reports_bad_ones_and_measures_a_torn_tail(tmp_path: Path) -> None:
    good, labels = _record().to_line(), _record(KIND_LABELS, t=2.5).to_line()
    torn = _record(t=3.5).to_line()[:40]
    (tmp_path / INDEX).write_bytes(good + b"\n" + b"{oops}\n" + labels + torn)
    scan = read_index(tmp_path)
    assert scan.exists
    assert [(r.kind, r.line) for r in scan.records] == [(KIND_PAIR, 1), (KIND_LABELS, 4)]
    assert [n for n, _ in scan.bad_lines] == [3]
    assert scan.good_size == len(good) + 1 + len(b"{oops}\n") + len(labels) and scan.torn_bytes == 40
    assert list(scan.latest(KIND_LABELS)) == ["0" * 32]


def test_a_missing_index_reads_as_empty(tmp_path: Path) -> None:
    scan = read_index(tmp_path)
    assert not scan.exists and scan.records == [] and scan.good_size == 0
