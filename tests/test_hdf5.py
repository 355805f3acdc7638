"""HDF5 export: same arrays, dtypes, shapes and attributes as the zarr store."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
import zarr
from fixtures import write_synthetic_dataset

from autopath_data.dataset import open_dataset
from autopath_data.dataset.hdf5 import export_hdf5, read_hdf5
from autopath_data.errors import DatasetError


@pytest.mark.parametrize("compression", ["gzip", "lzf"])
def test_hdf5_round_trip(tmp_path, compression):
    src = str(tmp_path / "ds.zarr")
    write_synthetic_dataset(src, n_shards=2, samples_per_shard=32, paths_per_shard=4)
    out = tmp_path / "ds.h5"
    export_hdf5(src, out, compression=compression)
    meta, arrays = read_hdf5(out)
    ds = open_dataset(src)
    assert meta == ds.metadata
    g = zarr.open_group(src, mode="r")
    names = [k for k in arrays if not k.startswith("worlds/items")]
    assert {f"samples/{f}" for f in ds.samples.keys()} <= set(names)
    for name in names:
        z = np.asarray(g[name][...])
        assert arrays[name].dtype == z.dtype and arrays[name].shape == z.shape, name
        np.testing.assert_array_equal(arrays[name], z, err_msg=name)
    np.testing.assert_array_equal(arrays["worlds/items/000001/circles"], ds.world(1).circles)
    with h5py.File(out, "r") as f:
        assert f["samples/sdf"].compression == compression
        assert f["samples/rho"].attrs["units"] == "m"
        assert f["worlds/items/000000"].attrs["hash"] == ds.world(0).content_hash
    with pytest.raises(DatasetError):
        read_hdf5(_plain(tmp_path))


def _plain(tmp_path):
    p = tmp_path / "plain.h5"
    with h5py.File(p, "w") as f:
        f["x"] = np.arange(3)
    return p
