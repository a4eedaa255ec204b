"""The dataset on disk: a crash-safe writer and a lazy reader (docs/dataset.md).

Writing (the store client)::

    with DatasetWriter(Path("data/run1")) as writer:
        writer.add_pair(pair)        # PairMessage
        writer.add_labels(labels)    # LabelMessage, before or after its pair

Reading (training, exports)::

    ds = open_dataset("data/run1", labelled=True)
    train, val, test = split(ds, (0.8, 0.1, 0.1), seed=0)
    for item in train:
        image, mask = item.std("cam0"), item.mask("cam0", "cable")
"""

from __future__ import annotations

from luvd.dataset.errors import (
    CorruptFileError,
    DatasetError,
    DatasetLockedError,
    DatasetWriteError,
    DiskFullError,
    NotADatasetError,
    UnwritableError,
)
from luvd.dataset.reader import Dataset, Item, open_dataset
from luvd.dataset.split import split
from luvd.dataset.writer import DatasetWriter

__all__ = [
    "CorruptFileError",
    "Dataset",
    "DatasetError",
    "DatasetLockedError",
    "DatasetWriteError",
    "DatasetWriter",
    "DiskFullError",
    "Item",
    "NotADatasetError",
    "UnwritableError",
    "open_dataset",
    "split",
]
