"""The object library (SPEC §10): one shared frozen base, per-object heads added one at a time.

1. :mod:`~mfpose.library.folder`: :class:`Library` (``open``, ``add``, ``remove``, ``names``, ``card``),
   the base's identity, the folder layout.
2. :mod:`~mfpose.library.presence`: the multi-label presence head, one logistic unit per object on the
   base's pooled features, learnt alone when the object is added.

The library's tracker, one base pass per frame and then only the present objects' heads, is
:class:`mfpose.tracker.library.LibraryTracker`.
"""

from mfpose.library.folder import BaseIdentity, Library, LibraryError, base_identity, valid_name, weights_hash
from mfpose.library.presence import PresenceHeads, fit_presence, image_features, pooled_features, presence_scores

__all__ = [
    "Library",
    "LibraryError",
    "BaseIdentity",
    "base_identity",
    "weights_hash",
    "valid_name",
    "PresenceHeads",
    "fit_presence",
    "image_features",
    "pooled_features",
    "presence_scores",
]
