"""The self-built object model (SPEC §13 ``model/``): a voted visual hull carved from the training frames'
poses and the Labeler's masks, coloured from the images, written as PLY with a card.

- :mod:`~mfpose.model.carve`: :class:`View`, :class:`VoxelGrid`, the vote and the coarse-to-fine carve.
- :mod:`~mfpose.model.object_model`: :class:`ObjectModel` (``build``, ``save``, ``load``), surface colours.
- :mod:`~mfpose.model.render`: point splatting with a z-buffer (depth maps, pictures).
- :mod:`~mfpose.model.build`: ``mfpose model build DATA RUN`` on a dataset and a Labeler run.
- :mod:`~mfpose.model.evaluate`: distances to the simulator's object (simulation only).
- :mod:`~mfpose.model.figure`: the turntable contact sheet.
"""

from mfpose.model.carve import View, VoxelGrid
from mfpose.model.object_model import ModelError, ObjectModel

__all__ = ["ObjectModel", "ModelError", "View", "VoxelGrid"]
