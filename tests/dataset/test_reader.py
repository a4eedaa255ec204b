"""The reader's views (robots, labelled, slices), pickling for DataLoader workers, and splits."""

from __future__ import annotations

import pickle
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from luvd.dataset import DatasetError, DatasetWriter, open_dataset, split
from luvd.dataset.split import assign
from tests.dataset.helpers import make_labels, make_pair, pair_id


def build(root: Path, robots: dict[str, range]) -> None:
    with DatasetWriter(root) as writer:
        for robot, seqs in robots.items():
            for seq in seqs:
                pair = make_pair(robot, seq, cameras=("cam0",))
                writer.add_pair(pair)
                if seq % 2 == 0:
                    writer.add_labels(make_labels(pair))


def test_views_filter_by_robot_and_labels(tmp_path: Path) -> None:
    build(tmp_path, {"arm-1": range(6), "arm-2": range(3)})
    ds = open_dataset(tmp_path)
    assert len(ds) == 9 and ds.robots == ["arm-1", "arm-2"]
    assert [i.seq for i in ds.filter(robots=["arm-2"])] == [0, 1, 2]
    assert len(open_dataset(tmp_path, robots={"arm-1"}, labelled=True)) == 3
    assert [i.labelled for i in ds.filter(labelled=False)] == [False] * 4
    assert [i.seq for i in ds[2:5]] == [2, 3, 4] and ds[-1].robot == "arm-2"
    assert ds.get(pair_id("arm-1", 4)).seq == 4
    with pytest.raises(KeyError):
        ds.filter(robots=["arm-2"]).get(pair_id("arm-1", 4))
    with pytest.raises(KeyError, match="not labelled"):
        ds[1].mask("cam0", "cable")
    with pytest.raises(KeyError, match="no camera"):
        ds[0].std("cam7")


def test_datasets_and_items_pickle_for_dataloader_workers(tmp_path: Path) -> None:
    build(tmp_path, {"arm-1": range(2)})
    ds = open_dataset(tmp_path)
    back = pickle.loads(pickle.dumps(ds))
    assert [i.pair_id for i in back] == ds.pair_ids
    item = pickle.loads(pickle.dumps(ds[0]))
    assert np.array_equal(item.mask("cam0", "cable"), ds[0].mask("cam0", "cable"))


def test_split_is_deterministic_disjoint_and_complete(tmp_path: Path) -> None:
    build(tmp_path, {"arm-1": range(30), "arm-2": range(10)})
    ds = open_dataset(tmp_path)
    parts = split(ds, (0.8, 0.1, 0.1), seed=3)
    again = split(open_dataset(tmp_path), (0.8, 0.1, 0.1), seed=3)
    assert [p.pair_ids for p in parts] == [p.pair_ids for p in again]
    ids = [pid for p in parts for pid in p.pair_ids]
    assert sorted(ids) == sorted(ds.pair_ids) and len(set(ids)) == len(ids)
    assert [p.pair_ids for p in split(ds, seed=4)] != [p.pair_ids for p in parts]
    assert split(ds.filter(robots=["arm-2"]), seed=3)[0].robots == ["arm-2"]


def test_a_split_is_stable_when_pairs_are_appended(tmp_path: Path) -> None:
    build(tmp_path, {"arm-1": range(12)})
    before = split(open_dataset(tmp_path), (0.5, 0.5), seed=0)
    build(tmp_path, {"arm-1": range(12, 24)})
    after = split(open_dataset(tmp_path), (0.5, 0.5), seed=0)
    for old, new in zip(before, after):
        assert set(old.pair_ids) <= set(new.pair_ids)


def test_split_fractions_hold_on_many_pairs_and_bad_fractions_are_refused() -> None:
    counts = Counter(assign(f"{i:032x}", (0.8, 0.1, 0.1), seed=0) for i in range(20000))
    assert abs(counts[0] / 20000 - 0.8) < 0.015 and abs(counts[2] / 20000 - 0.1) < 0.015
    assert {assign(f"{i:032x}", (0.0, 1.0)) for i in range(100)} == {1}
    for bad in [(), (-0.1, 1.1), (0.0, 0.0), (float("nan"), 1.0)]:
        with pytest.raises(DatasetError, match="fractions"):
            assign("0" * 32, bad)
