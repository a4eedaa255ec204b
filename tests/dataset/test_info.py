"""``luvd dataset info``: counts, time span, and every bad or missing file, with exit status 1."""

from __future__ import annotations

import argparse
import asyncio
import json
from pathlib import Path

import numpy as np
import pytest

from luvd import protocol
from luvd.dataset import DatasetWriter, NotADatasetError
from luvd.dataset.info import add_command, summarize
from tests.dataset.helpers import T0, H, W, make_labels, make_pair


def run_info(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    parser = argparse.ArgumentParser(prog="luvd")
    add_command(parser.add_subparsers())
    args = parser.parse_args(["dataset", "info", *argv])
    rc = asyncio.run(args.run(args))
    return rc, capsys.readouterr().out


def build(root: Path) -> None:
    with DatasetWriter(root) as writer:
        for robot, seqs in (("arm-1", (0, 1, 2, 4)), ("arm-2", (0, 1))):
            for seq in seqs:
                pair = make_pair(robot, seq)
                writer.add_pair(pair)
                if seq != 1:
                    writer.add_labels(make_labels(pair))
        writer.add_labels(make_labels(make_pair("arm-3", 9)))  # its pair never came


def test_info_counts_per_robot_class_and_camera_and_the_time_span(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    build(tmp_path)
    rc, out = run_info(capsys, str(tmp_path), "--json")
    s = json.loads(out)
    assert rc == 0 and s["ok"] and s["bad_files"] == [] and s["bad_index_lines"] == []
    assert (s["pairs"], s["labelled"], s["unlabelled"], s["labels_without_pair"]) == (6, 4, 2, 1)
    assert s["robots"]["arm-1"] == {"pairs": 4, "labelled": 3, "seq_first": 0, "seq_last": 4, "seq_missing": 1}
    assert s["robots"]["arm-2"]["pairs"] == 2
    assert s["cameras"] == {"cam0": 6, "cam1": 6}
    # labels.json of every labelled pair, the one waiting for its pair included: 5 x 2 cameras
    assert s["classes"]["cable"] == {
        "kind": "mask",
        "images": 10,
        "present": 10,
        "area_px": 10 * 200,
        "keypoints": 0,
        "count_failed": 0,
    }
    assert s["classes"]["corner"]["keypoints"] == 10 and s["classes"]["tape"]["present"] == 0
    assert s["labellers"] == [{"labeller_version": "0.1.0", "threshold_hash": "abc123", "hdr": "best", "pairs": 5}]
    assert s["time"]["first"] == T0 + 0.5 and s["time"]["span_s"] == 4.0
    rc, text = run_info(capsys, str(tmp_path))
    assert (
        rc == 0 and "robot arm-1: 4 pairs, 3 labelled, seq 0..4, 1 seq missing" in text and text.rstrip().endswith("ok")
    )


def test_info_reports_a_corrupted_png_and_a_missing_file_and_fails(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    build(tmp_path)
    pair_dir = tmp_path / "pairs" / "arm-1"
    first, second = sorted(pair_dir.iterdir())[:2]
    png = first / "cam0.uv.1.png"
    data = bytearray(png.read_bytes())
    data[len(data) // 2 :] = bytes(len(data) - len(data) // 2)  # same size, zeroed second half
    png.write_bytes(bytes(data))
    (second / "cam1.std.png").unlink()
    rc, out = run_info(capsys, str(tmp_path), "--json")
    s = json.loads(out)
    assert rc == 1 and not s["ok"] and s["bad_records"] == 2
    bad = {b["path"].split("/", 2)[2]: b["problem"] for b in s["bad_files"]}
    assert bad == {
        f"{first.name}/cam0.uv.1.png": "blake3 differs from the index (the file changed after it was committed)",
        f"{second.name}/cam1.std.png": "missing",
    }
    rc, text = run_info(capsys, str(tmp_path))
    assert rc == 1 and "BAD pairs/arm-1/" in text and "missing" in text


def test_info_decodes_every_png_even_one_whose_checksum_matches(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pair = make_pair()
    good = make_labels(pair)
    header = good.cameras["cam0"].classes["cable"].mask_png[:33]  # signature and IHDR: what the wire checks
    broken = protocol.ClassLabels(kind="mask", shape=(H, W), mask_png=header + b"\x00" * 40, area=0, bbox=None)
    labels = protocol.LabelMessage(
        **{
            **{
                k: getattr(good, k)
                for k in (
                    "pair_id",
                    "seq",
                    "rig",
                    "robot",
                    "worker",
                    "labeller_version",
                    "threshold_hash",
                    "hdr",
                    "t_labelled",
                    "label_ms",
                )
            },
            "cameras": {"cam0": protocol.CameraLabels(shape=(H, W), classes={"cable": broken})},
        }
    )
    with DatasetWriter(tmp_path) as writer:
        writer.add_pair(pair)
        writer.add_labels(labels)
    rc, out = run_info(capsys, str(tmp_path), "--json")
    s = json.loads(out)
    assert rc == 1 and [b["problem"] for b in s["bad_files"]] == ["PNG does not decode"]


def test_info_reports_a_damaged_index_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with DatasetWriter(tmp_path) as writer:
        writer.add_pair(make_pair("arm-1", 0))
    with (tmp_path / "index.jsonl").open("ab") as f:
        f.write(b'{"v":1,"kind":"pair","pair_id":"00"}\n')
    with DatasetWriter(tmp_path) as writer:  # a damaged line does not stop the writer
        writer.add_pair(make_pair("arm-1", 1))
    rc, out = run_info(capsys, str(tmp_path), "--json")
    s = json.loads(out)
    assert rc == 1 and s["pairs"] == 2 and s["bad_index_lines"][0]["line"] == 2
    assert s["bad_index_lines"][0]["problem"] == "field 't' must be a finite number, got None"


def test_info_warns_about_leftovers_of_a_crash_without_failing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with DatasetWriter(tmp_path) as writer:
        writer.add_pair(make_pair())
    directory = next((tmp_path / "pairs").glob("*/*"))
    (directory / ".tmp-labels.json.01234567").write_bytes(b"{")
    (directory / "cam0.mask.cable.png").write_bytes(np.zeros(8, np.uint8).tobytes())
    with (tmp_path / "index.jsonl").open("ab") as f:
        f.write(b'{"v":1,"ki')
    rc, out = run_info(capsys, str(tmp_path), "--json")
    s = json.loads(out)
    assert rc == 0 and len(s["warnings"]) == 3


def test_info_on_a_directory_that_is_no_dataset(tmp_path: Path) -> None:
    with pytest.raises(NotADatasetError, match="is this a luvd dataset"):
        summarize(tmp_path)
