"""The object library (SPEC §10): one shared frozen base, per-object heads added one at a time.

1. :mod:`~mfpose.library.folder`: :class:`Library` (``open``, ``add``, ``remove``, ``names``, ``card``),
   the base's identity, the folder layout.
2. :mod:`~mfpose.library.presence`: the multi-label presence head, one logistic unit per object on each
   cell of the base's feature map, learnt alone from the object's masks when it is added.

The library's tracker, one base pass per frame and then only the present objects' heads, is
:class:`mfpose.tracker.tracker.LibraryTracker`.
"""

from mfpose.library.folder import BaseIdentity, Library, LibraryError, base_identity, valid_name, weights_hash
from mfpose.library.presence import (
    PresenceHeads,
    PresenceUnit,
    cell_coverage,
    feature_maps,
    fit_presence,
    fit_presence_map,
    object_region,
    presence_scores,
)

__all__ = [
    "Library",
    "LibraryError",
    "BaseIdentity",
    "base_identity",
    "weights_hash",
    "valid_name",
    "PresenceHeads",
    "PresenceUnit",
    "cell_coverage",
    "feature_maps",
    "fit_presence",
    "fit_presence_map",
    "object_region",
    "presence_scores",
]
