"""The Approximate Labeler (SPEC §4, thesis §3.3): class labels in, approximate masks out.

1. :mod:`~mfpose.labeler.classifier`: train the GAP-HiRes classifier (SOL or MOL) on the images,
   whose class is implicit in which object the robot held (``noclass``: empty gripper).
2. :mod:`~mfpose.labeler.saliency`: the CAM (fc8 map of the top class) and the guided-backprop CSM.
3. :mod:`~mfpose.labeler.approximate_mask`: Algorithm 1 (CAM spotlight, CSM foreground, GrabCut).
4. :mod:`~mfpose.labeler.label`: :func:`label_dataset` writes one mask PNG per image, ``RUN/masks/<image path>.png``
   (object = 255), and the CAM-only mask beside it under ``RUN/labeler/cam_masks/``; resumable.
5. :mod:`~mfpose.labeler.figure`: the 12-panel figure of the thesis' Appendix A.
6. :mod:`~mfpose.labeler.evaluate`: IoU against the simulator's masks (the only module here that
   reads ground truth; nothing above imports it).

Run layout::

    RUN/labeler/checkpoint.pt     model, optimiser, scheduler, step, RNG, config (resumable)
    RUN/labeler/config.json       the LabelerConfig the classifier was trained with
    RUN/labeler/train_log.json    loss history, classifier accuracy per split
    RUN/labeler/label_log.json    per frame: top class, probabilities, mask source, pixels
    RUN/labeler/cam_masks/...     CAM-only masks (the baseline)
    RUN/masks/<image path>.png    the approximate masks, same relative path as the image
"""

from mfpose.labeler.label import (
    ALGORITHM_FIELDS,
    FrameLabel,
    apply_overrides,
    cam_mask_path,
    classifier_input,
    kinematic_prior,
    label_dataset,
    label_frame,
    mask_path,
)

__all__ = [
    "ALGORITHM_FIELDS",
    "FrameLabel",
    "apply_overrides",
    "cam_mask_path",
    "classifier_input",
    "kinematic_prior",
    "label_dataset",
    "label_frame",
    "mask_path",
]
