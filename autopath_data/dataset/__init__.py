"""The AutoPath dataset: a sharded zarr v3 store described by ``schemas/autopath-dataset-v1.json``.

One module per job:

- the schema file and the field spec (``FieldSpec`` per array, ``fields(group)``) live one stage
  down, in ``autopath_data.fields``, so canonical pair assembly reads them too;
- ``store``: locations (paths, fsspec URLs), manifest markers, store ownership, the lease;
- ``layout``: ``DatasetLayout`` (sizes + storage), ``StorageConfig`` (``[storage]``), codecs;
- ``metadata``: building and validating the root metadata, provenance;
- ``writer``: ``DatasetWriter`` (crash-safe, one writer per shard);
- ``reader``: ``open_dataset`` / ``AutoPathDataset`` (verified reads);
- ``stats``: streaming per-field statistics (``compute_stats``);
- ``validate``: ``scan_store``, ``dataset_info``, ``validate_dataset``;
- ``chunks``, ``torch_data``: fast SDF decode and the torch loaders (ranks from
  ``torch.distributed``, equal per-rank counts, ``state_dict`` resume);
- ``export`` (``export(src, out, format)``) with ``export_common`` and one module per format:
  ``hdf5``, ``export_parquet``, ``export_lerobot``, ``export_robomimic`` (docs/interop.md).
"""

from autopath_data.dataset.layout import DatasetLayout, StorageConfig
from autopath_data.dataset.metadata import validate_metadata
from autopath_data.dataset.reader import AutoPathDataset, SampleSelection, decode_sdf, open_dataset
from autopath_data.dataset.writer import DatasetWriter
from autopath_data.fields import SCHEMA_VERSION, FieldSpec, fields, load_schema

__all__ = [
    "SCHEMA_VERSION",
    "AutoPathDataset",
    "DatasetLayout",
    "DatasetWriter",
    "FieldSpec",
    "SampleSelection",
    "StorageConfig",
    "decode_sdf",
    "fields",
    "load_schema",
    "open_dataset",
    "validate_metadata",
]
