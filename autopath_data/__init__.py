"""AutoPath-Data: expert navigation data for learning AutoPath's goal-conditioned path prior."""

__version__ = "0.1.0"


def __getattr__(name: str):
    # Lazy: importing the package must not pull in zarr.
    if name == "open_dataset":
        from autopath_data.dataset.reader import open_dataset

        return open_dataset
    raise AttributeError(f"module 'autopath_data' has no attribute {name!r}")
