"""A sha256 of every array of a job's store, to show that a change moved no result.

    python -m bench.fingerprint JOBDIR > before.json     # on the old checkout
    python -m bench.fingerprint JOBDIR > after.json      # on the new one, a fresh job
    diff before.json after.json                          # empty: bit-identical

Prints JSON ``{array name: [dtype, shape, first 16 hex digits of the sha256 of its
C-order bytes]}`` over every array of ``JOBDIR/store.zarr``, visibility and
``radiosity/B`` included.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import click
import numpy as np
import zarr


def fingerprint(store_path) -> dict:
    """``{name: [dtype, shape, sha256 prefix]}`` of every array under the zarr group ``store_path``."""
    out = {}

    def walk(group, prefix):
        for name, member in group.members():
            path = prefix + name
            if isinstance(member, zarr.Group):
                walk(member, path + "/")
            else:
                data = np.ascontiguousarray(member[...])
                out[path] = [str(data.dtype), list(data.shape), hashlib.sha256(data.tobytes()).hexdigest()[:16]]

    walk(zarr.open_group(str(store_path), mode="r"), "")
    return out


@click.command()
@click.argument("job_dir", type=click.Path(exists=True, file_okay=False))
def main(job_dir):
    """Print the fingerprint of JOB_DIR's store as JSON."""
    click.echo(json.dumps(fingerprint(Path(job_dir) / "store.zarr"), indent=1, sort_keys=True))


if __name__ == "__main__":
    main()
