"""The writer and the reader together, on real directories: round trips, joins, idempotence, resume."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from luvd import protocol
from luvd.dataset import (
    DatasetError,
    DatasetLockedError,
    DatasetWriter,
    NotADatasetError,
    open_dataset,
)
from luvd.dataset.index import read_index
from luvd.dataset.info import summarize
from luvd.errors import LuvdError
from tests.dataset.helpers import H, W, image, make_labels, make_pair, make_shot


def files_under(root: Path) -> set[str]:
    return {p.relative_to(root).as_posix() for p in (root / "pairs").rglob("*") if p.is_file()}


def indexed(root: Path) -> set[str]:
    return {e.path for r in read_index(root).records for e in r.files}


def test_round_trip_pair_and_labels(tmp_path: Path) -> None:
    pair = make_pair("arm-1", 3)
    labels = make_labels(pair)
    with DatasetWriter(tmp_path / "ds") as writer:
        assert writer.add_pair(pair) and writer.add_labels(labels)
        assert writer.has_pair(pair.pair_id) and writer.has_labels(pair.pair_id)
        assert writer.seqs() == {"arm-1": {3}}
    ds = open_dataset(tmp_path / "ds")
    assert len(ds) == 1 and ds.problems == ()
    item = ds[0]
    assert (item.pair_id, item.seq, item.robot, item.rig, item.labelled) == (pair.pair_id, 3, "arm-1", "lab", True)
    assert item.cameras == ["cam0", "cam1"]
    for cam, shot in pair.cameras.items():
        assert np.array_equal(item.std(cam), shot.std) and item.std(cam).dtype == np.uint8
        uv = item.uv(cam)
        assert len(uv) == len(shot.uv) and all(np.array_equal(a, b) for a, b in zip(uv, shot.uv))
        assert item.classes(cam) == ["cable", "corner", "tape"]
        for cls, lab in labels.cameras[cam].classes.items():
            assert np.array_equal(item.mask(cam, cls), lab.mask())
        assert item.keypoints(cam, "corner") == list(labels.cameras[cam].classes["corner"].keypoints)
        assert item.keypoints(cam, "cable") == []
    meta = item.meta
    assert meta["meta"] == {"episode": 0, "task": "towel", "blob": {"$base64": "AAE="}, "pose": [0.1, 0.2]}
    assert meta["request_id"] == "arm-1:3" and meta["coalesced_with"] == ["arm-9"]
    assert meta["lights"] == {"uv": {"role": "uv"}, "white": {"role": "white"}}
    assert (
        meta["timings"]["t_request"] == pair.t_request and meta["timings"]["t_uv"]["cam0"] == pair.cameras["cam0"].t_uv
    )
    assert meta["exposures"]["cam0"]["uv_exposures"] == [100.0, 30.0]
    assert meta["verify"]["cam1"] == pair.cameras["cam1"].verify
    lab = meta["labels"]
    assert (lab["labeller_version"], lab["threshold_hash"], lab["hdr"], lab["worker"]) == (
        "0.1.0",
        "abc123",
        "best",
        "w1",
    )
    assert lab["t_labelled"] == labels.t_labelled
    cable = lab["cameras"]["cam0"]["classes"]["cable"]
    assert cable["area"] == labels.cameras["cam0"].classes["cable"].area
    assert cable["bbox"] == list(labels.cameras["cam0"].classes["cable"].bbox)
    assert set(cable) >= {"contrast", "saturated", "count_ok", "keypoints", "kind"}
    assert lab["cameras"]["cam0"]["classes"]["tape"]["bbox"] is None


def test_masks_are_written_as_they_came_and_images_are_png(tmp_path: Path) -> None:
    pair = make_pair()
    labels = make_labels(pair)
    with DatasetWriter(tmp_path) as writer:
        writer.add_pair(pair)
        writer.add_labels(labels)
    item = open_dataset(tmp_path)[0]
    assert (item.directory / "cam0.mask.cable.png").read_bytes() == labels.cameras["cam0"].classes["cable"].mask_png
    for path in item.directory.glob("*.png"):
        assert path.read_bytes().startswith(b"\x89PNG\r\n\x1a\n")
    assert not list(tmp_path.rglob("*.jp*g"))


@pytest.mark.parametrize("enc", ["raw", "png"])
def test_pairs_from_either_wire_encoding_store_the_same_pixels(tmp_path: Path, enc: str) -> None:
    pair = make_pair()
    received = protocol.PairMessage.decode(pair.encode(enc))
    with DatasetWriter(tmp_path) as writer:
        writer.add_pair(received)
    item = open_dataset(tmp_path)[0]
    assert np.array_equal(item.std("cam1"), pair.cameras["cam1"].std)


def test_a_shot_already_png_encoded_is_written_without_recompressing(tmp_path: Path) -> None:
    pair = make_pair()
    wire = pair.to_map("png")  # what a publisher in this process already paid for
    with DatasetWriter(tmp_path) as writer:
        writer.add_pair(pair)
    item = open_dataset(tmp_path)[0]
    assert (item.directory / "cam0.uv.1.png").read_bytes() == wire["cameras"]["cam0"]["uv"][1]["data"]


def test_a_png_pair_kept_compressed_is_written_as_it_came(tmp_path: Path) -> None:
    # What the storage writer does: no PNG is decompressed, none compressed again.
    pair = make_pair()
    data = pair.encode("png")
    wire = protocol.PairMessage.decode(data).to_map("png")  # the PNGs as sent
    received = protocol.PairMessage.decode(data, pixels=False)
    with DatasetWriter(tmp_path) as writer:
        writer.add_pair(received)
    item = open_dataset(tmp_path)[0]
    for cam in ("cam0", "cam1"):
        assert (item.directory / f"{cam}.std.png").read_bytes() == wire["cameras"][cam]["std"]["data"]
        assert np.array_equal(item.std(cam), pair.cameras[cam].std)
        assert all(np.array_equal(a, b) for a, b in zip(item.uv(cam), pair.cameras[cam].uv, strict=True))


def test_writer_threads_write_the_same_files_as_one_thread(tmp_path: Path) -> None:
    pair = make_pair()
    for threads in (1, 3):
        with DatasetWriter(tmp_path / str(threads), threads=threads, writers=threads) as writer:
            writer.add_pair(protocol.PairMessage.decode(pair.encode("raw")))
    one, three = (read_index(tmp_path / n).records[0].files for n in ("1", "3"))
    assert [(f.path, f.digest) for f in one] == [(f.path, f.digest) for f in three]
    with pytest.raises(ValueError, match="threads"):
        DatasetWriter(tmp_path / "0", threads=0)
    with pytest.raises(ValueError, match="writers"):
        DatasetWriter(tmp_path / "0", writers=0)


def test_uint16_and_single_channel_images_keep_shape_and_dtype(tmp_path: Path) -> None:
    shot = make_shot(5)
    deep = protocol.CameraShot(
        std=image(1, (H, W, 1)),
        t_std=1.0,
        std_exposure=1.0,
        std_gain=1.0,
        uv=[image(2, (H, W), np.uint16)],
        uv_exposures=[1.0],
        uv_gain=1.0,
        t_uv=[1.1],
        verify=shot.verify,
    )
    pair = make_pair()
    pair = protocol.PairMessage(
        **{
            k: getattr(pair, k)
            for k in ("pair_id", "seq", "rig", "robot", "request_id", "t_request", "t_published", "lights")
        },
        cameras={"mono": deep},
    )
    with DatasetWriter(tmp_path) as writer:
        writer.add_pair(pair)
    item = open_dataset(tmp_path)[0]
    assert item.std("mono").shape == (H, W, 1) and np.array_equal(item.std("mono"), deep.std)
    assert item.uv("mono")[0].dtype == np.uint16 and np.array_equal(item.uv("mono")[0], deep.uv[0])


def test_non_json_meta_values_are_kept_losslessly_described(tmp_path: Path) -> None:
    pair = make_pair()
    pair = protocol.PairMessage(
        **{
            **{
                k: getattr(pair, k)
                for k in (
                    "pair_id",
                    "seq",
                    "rig",
                    "robot",
                    "request_id",
                    "t_request",
                    "t_published",
                    "lights",
                    "cameras",
                )
            },
            "meta": {"nan": float("nan"), "inf": float("-inf"), "big": 2**64 - 1},
        }
    )
    with DatasetWriter(tmp_path) as writer:
        writer.add_pair(pair)
    meta = open_dataset(tmp_path)[0].meta["meta"]
    assert meta == {"nan": {"$float": "nan"}, "inf": {"$float": "-inf"}, "big": 2**64 - 1}
    json.loads((open_dataset(tmp_path)[0].directory / "pair.json").read_text())  # strict JSON, no NaN literal


def test_labels_before_their_pair_are_kept_and_joined(tmp_path: Path) -> None:
    pair = make_pair("arm-2", 7)
    labels = make_labels(pair)
    with DatasetWriter(tmp_path) as writer:
        assert writer.add_labels(labels)
        assert writer.has_labels(pair.pair_id) and not writer.has_pair(pair.pair_id)
        assert writer.seqs() == {}
        assert len(open_dataset(tmp_path)) == 0  # labels alone are no item
    with DatasetWriter(tmp_path) as writer:  # and they survive a restart before the pair comes
        assert writer.has_labels(pair.pair_id) and not writer.add_labels(labels)
        assert writer.add_pair(pair)
    item = open_dataset(tmp_path)[0]
    assert item.labelled and item.meta["labels"]["pair_id"] == pair.pair_id
    assert np.array_equal(item.mask("cam1", "cable"), labels.cameras["cam1"].classes["cable"].mask())


def test_adding_twice_writes_nothing_new(tmp_path: Path) -> None:
    pair = make_pair()
    with DatasetWriter(tmp_path) as writer:
        assert writer.add_pair(pair) and writer.add_labels(make_labels(pair))
        size = (tmp_path / "index.jsonl").stat().st_size
        before = {p: p.stat().st_mtime_ns for p in (tmp_path / "pairs").rglob("*.png")}
        assert not writer.add_pair(pair)
        assert not writer.add_pair(protocol.PairMessage.decode(pair.encode("png")))
        assert not writer.add_labels(make_labels(pair))
        assert (tmp_path / "index.jsonl").stat().st_size == size
        assert {p: p.stat().st_mtime_ns for p in (tmp_path / "pairs").rglob("*.png")} == before
    with DatasetWriter(tmp_path) as writer:
        assert not writer.add_pair(pair)
    assert len(read_index(tmp_path).records) == 2


def test_resume_after_reopen(tmp_path: Path) -> None:
    pairs = [make_pair("arm-1", s) for s in range(4)] + [make_pair("arm-2", s) for s in (0, 2)]
    with DatasetWriter(tmp_path) as writer:
        for p in pairs[:3]:
            writer.add_pair(p)
        writer.add_labels(make_labels(pairs[0]))
    with DatasetWriter(tmp_path) as writer:
        assert writer.seqs() == {"arm-1": {0, 1, 2}}
        assert writer.has_labels(pairs[0].pair_id) and not writer.has_labels(pairs[1].pair_id)
        assert [writer.add_pair(p) for p in pairs] == [False] * 3 + [True] * 3
        assert writer.seqs() == {"arm-1": {0, 1, 2, 3}, "arm-2": {0, 2}}
        assert len(writer) == 6
    ds = open_dataset(tmp_path)
    assert [i.pair_id for i in ds] == [p.pair_id for p in pairs]  # index order
    assert files_under(tmp_path) == indexed(tmp_path)


def test_a_second_writer_is_refused_until_the_first_closes(tmp_path: Path) -> None:
    with DatasetWriter(tmp_path):
        with pytest.raises(DatasetLockedError, match=r"\.lock.*another writer") as info:
            DatasetWriter(tmp_path).open()
        assert isinstance(info.value, DatasetError) and isinstance(info.value, LuvdError)
    with DatasetWriter(tmp_path) as again:
        assert len(again) == 0


def test_a_closed_writer_says_so(tmp_path: Path) -> None:
    writer = DatasetWriter(tmp_path)
    with pytest.raises(DatasetError, match="not open"):
        writer.add_pair(make_pair())


def test_a_torn_last_index_line_is_dropped_and_appending_goes_on(tmp_path: Path) -> None:
    first, second = make_pair("arm-1", 0), make_pair("arm-1", 1)
    with DatasetWriter(tmp_path) as writer:
        writer.add_pair(first)
    index = tmp_path / "index.jsonl"
    good = index.read_bytes()
    with index.open("ab") as f:
        f.write(second_line(tmp_path, second)[:57])  # a crash in the middle of an append
    assert len(open_dataset(tmp_path)) == 1  # readers ignore the unfinished line
    with DatasetWriter(tmp_path) as writer:
        assert index.read_bytes() == good
        assert writer.add_pair(second)
    scan = read_index(tmp_path)
    assert scan.bad_lines == [] and scan.torn_bytes == 0 and len(scan.records) == 2
    assert len(open_dataset(tmp_path)) == 2


def second_line(tmp_path: Path, pair: protocol.PairMessage) -> bytes:
    other = tmp_path.parent / (tmp_path.name + "-other")
    with DatasetWriter(other) as writer:
        writer.add_pair(pair)
    return (other / "index.jsonl").read_bytes()


def test_a_record_whose_file_vanished_is_not_trusted_and_can_be_added_again(tmp_path: Path) -> None:
    pair = make_pair()
    with DatasetWriter(tmp_path) as writer:
        writer.add_pair(pair)
    victim = next((tmp_path / "pairs").rglob("cam1.std.png"))
    victim.unlink()
    ds = open_dataset(tmp_path)
    assert len(ds) == 0 and [p.problem for p in ds.problems] == ["missing"]
    with DatasetWriter(tmp_path) as writer:
        assert [p.path for p in writer.bad] == [victim.relative_to(tmp_path).as_posix()]
        assert not writer.has_pair(pair.pair_id) and writer.seqs() == {}
        assert writer.add_pair(pair)
    ds = open_dataset(tmp_path)
    assert len(ds) == 1 and ds.problems == () and np.array_equal(ds[0].std("cam1"), pair.cameras["cam1"].std)


def test_leftovers_of_an_interrupted_commit_are_removed_on_open(tmp_path: Path) -> None:
    pair = make_pair()
    with DatasetWriter(tmp_path) as writer:
        writer.add_pair(pair)
    directory = next((tmp_path / "pairs").glob("*/*"))
    (directory / ".tmp-cam0.mask.cable.png.0a1b2c3d").write_bytes(b"\x89PNG half")
    (directory / "cam0.mask.cable.png").write_bytes(b"renamed, index line never written")
    (tmp_path / ".tmp-dataset.json.00000000").write_bytes(b"{")
    stray = tmp_path / "pairs" / "arm-1" / ("00000009-" + "f" * 32)
    stray.mkdir()
    (stray / ".tmp-pair.json.00000000").write_bytes(b"")
    with DatasetWriter(tmp_path):
        pass
    assert files_under(tmp_path) == indexed(tmp_path)
    assert not list(tmp_path.rglob(".tmp-*")) and not stray.exists()


def test_a_missing_index_next_to_pairs_is_refused(tmp_path: Path) -> None:
    with DatasetWriter(tmp_path) as writer:
        writer.add_pair(make_pair())
    (tmp_path / "index.jsonl").unlink()
    with pytest.raises(DatasetError, match="index.jsonl is missing"):
        DatasetWriter(tmp_path).open()
    assert files_under(tmp_path)  # nothing was deleted


def test_a_directory_of_another_format_is_refused(tmp_path: Path) -> None:
    (tmp_path / "dataset.json").write_text('{"format": "something-else", "version": 3}')
    with pytest.raises(NotADatasetError, match="something-else"):
        DatasetWriter(tmp_path).open()
    with pytest.raises(NotADatasetError):
        open_dataset(tmp_path / "nowhere")


def test_a_new_dataset_digests_with_blake3_and_a_version_1_dataset_keeps_sha256(tmp_path: Path) -> None:
    new, old = tmp_path / "new", tmp_path / "old"
    with DatasetWriter(new) as writer:
        writer.add_pair(make_pair(seq=1))
    old.mkdir()
    (old / "dataset.json").write_text('{"format": "luvd-dataset", "version": 1, "created": 1700000000.0}')
    with DatasetWriter(old) as writer:  # resumed by this luvd
        writer.add_pair(make_pair(seq=1))
        writer.add_labels(make_labels(make_pair(seq=1)))
    assert json.loads((new / "dataset.json").read_text())["version"] == 2
    assert json.loads((old / "dataset.json").read_text())["version"] == 1
    for root, algorithm in ((new, "blake3"), (old, "sha256")):
        lines = [json.loads(line) for line in (root / "index.jsonl").read_text().splitlines()]
        assert all(set(f) == {"name", "size", algorithm} for line in lines for f in line["files"]), lines
        assert all(e.algorithm == algorithm for r in read_index(root).records for e in r.files)
        summary = summarize(root)
        assert summary["ok"], summary
    # A version-1 file that changed is found by its SHA-256.
    png = next((old / "pairs").rglob("cam0.std.png"))
    png.write_bytes(png.read_bytes()[:-1] + b"\x00")
    assert [b["problem"] for b in summarize(old)["bad_files"]] == [
        "sha256 differs from the index (the file changed after it was committed)"
    ]


def test_an_index_file_entry_needs_exactly_one_digest(tmp_path: Path) -> None:
    with DatasetWriter(tmp_path) as writer:
        writer.add_pair(make_pair())
    line = json.loads((tmp_path / "index.jsonl").read_text())
    first = line["files"][0]
    for broken in ({**first, "sha256": first["blake3"]}, {"name": first["name"], "size": first["size"]}):
        line["files"][0] = broken
        (tmp_path / "index.jsonl").write_text(json.dumps(line) + "\n")
        (bad,) = read_index(tmp_path).bad_lines
        assert "exactly one digest" in str(bad), bad


def test_files_are_world_readable_and_the_index_is_one_line_per_record(tmp_path: Path) -> None:
    pair = make_pair()
    with DatasetWriter(tmp_path) as writer:
        writer.add_pair(pair)
        writer.add_labels(make_labels(pair))
    lines = (tmp_path / "index.jsonl").read_text().splitlines()
    assert [json.loads(line)["kind"] for line in lines] == ["pair", "labels"]
    assert all(os.stat(p).st_mode & 0o044 == 0o044 for p in (tmp_path / "pairs").rglob("*.png"))
