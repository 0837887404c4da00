"""The four stages: voxelize -> visibility -> propagate -> render, one module each.

Each stage reads what the previous one left in the job store and writes its
own arrays; ``pipeline/job.py`` calls them top to bottom.  The numeric work is
in ``workers/``; these modules move arrays between the store, dask and the
kernels.

    voxelize.py     scene -> voxels, normals, materials, emission weights, octree
    visibility.py   I(x, v) into the store: the interface of the two methods,
                    walk.py (visibility/hits) and parallel.py (visibility/lines)
    propagation.py  the one propagation loop; sweeps.py, a sweep over either store
    render.py       camera images from B
    keys.py         content keys of stored results
"""

from pipeline.stages.propagation import Radiosity, propagation_stage
from pipeline.stages.outputs import outputs_stage
from pipeline.stages.render import render_stage
from pipeline.stages.visibility import Visibility, visibility_stage
from pipeline.stages.voxelize import Voxels, voxelize_stage

__all__ = ["Radiosity", "Visibility", "Voxels", "outputs_stage", "propagation_stage", "render_stage", "visibility_stage",
           "voxelize_stage"]
