"""Export a store into the formats robot-learning tools read: ``export(src, out, format)``.

``FORMATS``: ``hdf5`` (``hdf5.py``), ``parquet`` (``export_parquet.py``), ``lerobot``
(``export_lerobot.py``), ``robomimic`` (``export_robomimic.py``); what they share (the options,
the by-world split, episodes, progress) is in ``export_common.py``.
"""

from __future__ import annotations

import os
from typing import Any

from autopath_data.dataset.export_common import ExportOptions, Progress
from autopath_data.errors import DatasetError

FORMATS = ("hdf5", "parquet", "lerobot", "robomimic")
DIRECTORY_FORMATS = ("parquet", "lerobot")  # written as a folder; the others as one file


def export(
    src: str | os.PathLike, out: str | os.PathLike, fmt: str, progress: Progress = None, **opts
) -> dict[str, Any]:
    """Export the store at ``src`` to ``out`` in format ``fmt`` (one of ``FORMATS``); ``opts``:
    ``ExportOptions`` fields (hdf5: ``compression`` only). Returns the exporter's summary."""
    if fmt == "hdf5":
        from autopath_data.dataset.hdf5 import export_hdf5

        return export_hdf5(src, out, progress=progress, **opts)
    if fmt == "parquet":
        from autopath_data.dataset.export_parquet import export_parquet as run
    elif fmt == "lerobot":
        from autopath_data.dataset.export_lerobot import export_lerobot as run
    elif fmt == "robomimic":
        from autopath_data.dataset.export_robomimic import export_robomimic as run
    else:
        raise DatasetError(f"--format: unsupported {fmt!r} (supported: {', '.join(FORMATS)})")
    return run(src, out, ExportOptions(**opts), progress)
