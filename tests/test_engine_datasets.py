"""Each dataset type honours the contract: save, exists, load round trip, describe."""

import numpy as np
import pandas as pd
import pytest

from ggd_flow.engine import datasets as d
from ggd_flow.engine.inspect import frame_to_image


def test_zarr_array_and_group(tmp_path):
    single = d.ZarrDataset(tmp_path / "a.zarr")
    assert not single.exists()
    data = np.arange(2 * 3 * 4 * 3, dtype=np.uint8).reshape(2, 3, 4, 3)
    single.save(data, attrs={"source": "test"})
    loaded = single.load()
    assert np.array_equal(loaded[:], data) and loaded.chunks == (1, 3, 4, 3) and loaded.attrs["source"] == "test"
    info = single.describe()
    assert info["arrays"]["/"]["shape"] == [2, 3, 4, 3] and info["attributes"] == {"source": "test"}
    group = d.ZarrDataset(tmp_path / "g.zarr")
    group.save({"prob": np.zeros((2, 3, 4), np.float16), "mask": np.ones((2, 3, 4), bool)})
    assert sorted(group.describe()["arrays"]) == ["mask", "prob"]
    assert group.load()["mask"].dtype == bool


def test_streaming_array(tmp_path):
    array = d.create_zarr_array(tmp_path / "s.zarr", None, (3, 5, 2), "float16", {"k": 1})
    array[1] = 2.0
    reopened = d.ZarrDataset(tmp_path / "s.zarr").load()
    assert reopened.shape == (3, 5, 2) and float(reopened[1].sum()) == 20.0 and float(reopened[0].sum()) == 0.0
    named = d.create_zarr_array(tmp_path / "grp.zarr", "flow", (2, 4, 4, 2), "float16")
    assert named.chunks == (1, 4, 4, 2)


def test_parquet_round_trip_with_metadata(tmp_path):
    ds = d.ParquetDataset(tmp_path / "t.parquet")
    ds.save({"index": np.arange(3), "timestamp": np.array([0.0, 0.1, 0.2])}, metadata={"mean_J": 0.5})
    table = ds.load()
    assert isinstance(table, pd.DataFrame) and list(table.columns) == ["index", "timestamp"]
    assert ds.describe()["rows"] == 3
    import pyarrow.parquet as pq

    assert pq.read_schema(ds.filepath).metadata[b"mean_J"] == b"0.5"


def test_json_and_images(tmp_path):
    js = d.JsonDataset(tmp_path / "x.json")
    js.save({"a": np.float32(1.5), "b": np.arange(2)})
    assert js.load() == {"a": 1.5, "b": [0, 1]}
    images = d.ImageFolderDataset(tmp_path / "imgs")
    images.save([np.zeros((4, 5, 3), np.uint8), np.full((4, 5), 7, np.uint8)])
    assert [p.name for p in images.load()] == ["00000.png", "00001.png"]


def test_the_engine_knows_only_generic_types():
    assert sorted(d.DATASET_TYPES) == ["image_folder", "json", "parquet", "zarr"]


@pytest.mark.parametrize(
    "frame, shape",
    [
        (np.zeros((4, 5, 3), np.uint8), (4, 5, 3)),
        (np.ones((4, 5), bool), (4, 5)),
        (np.random.default_rng(0).normal(size=(4, 5, 16)).astype(np.float16), (4, 5, 3)),
        (np.random.default_rng(0).normal(size=(4, 5, 2)), (4, 5)),
        (np.full((4, 5), 3.0), (4, 5)),
    ],
)
def test_frame_to_image(frame, shape):
    image, meaning = frame_to_image(frame)
    assert image.dtype == np.uint8 and image.shape == shape and meaning
