"""The AutoPath dataset: a sharded zarr v3 store described by ``schemas/autopath-dataset-v1.json``.

``DatasetWriter`` (crash-safe, one writer per shard), ``open_dataset`` / ``AutoPathDataset``
(local paths and fsspec URLs), torch loaders in ``torch_data``, HDF5 export in ``hdf5``.
"""

from autopath_data.dataset.reader import AutoPathDataset, SampleSelection, decode_sdf, open_dataset
from autopath_data.dataset.schema import SCHEMA_VERSION, load_schema, validate_metadata
from autopath_data.dataset.writer import (
    DatasetLayout,
    DatasetWriter,
    StorageConfig,
    default_canonical,
    synthetic_shard,
    synthetic_worlds,
    write_synthetic_dataset,
)

__all__ = [
    "SCHEMA_VERSION",
    "AutoPathDataset",
    "DatasetLayout",
    "DatasetWriter",
    "SampleSelection",
    "StorageConfig",
    "decode_sdf",
    "default_canonical",
    "load_schema",
    "open_dataset",
    "synthetic_shard",
    "synthetic_worlds",
    "validate_metadata",
    "write_synthetic_dataset",
]
