"""Orchestration of discrete radiosity: config, scene files, dask, zarr stores, CLI.

The Python API (the same calls the ``radiosity`` command makes)::

    import pipeline
    result = pipeline.run("configs/cornell_box/cornell_box.toml", "job")   # JobResult
    pipeline.resume("job")
    pipeline.status("job")
    results = pipeline.open("job")       # Results: B, H per element; results.probe(points, normals)

The stages themselves, top to bottom, are in ``pipeline/job.py``.
"""

import importlib

__all__ = ["run", "resume", "status", "open", "JobResult", "load_config"]


def __getattr__(name):
    # Lazy, so that ``import pipeline.config`` does not import dask.
    if name in ("run", "resume", "status", "JobResult"):
        return getattr(importlib.import_module("pipeline.job"), name)
    if name == "open":
        return importlib.import_module("pipeline.results").open_results
    if name == "load_config":
        return importlib.import_module("pipeline.config").load_config
    raise AttributeError(f"module 'pipeline' has no attribute {name!r}")
