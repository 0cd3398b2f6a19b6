"""Regressor: image -> relative 6-DoF pose (thesis §3.5, SPEC §6).

1. :mod:`~mfpose.regressor.siblings`: VGGSibs (a shared base, position and orientation siblings) and variants.
2. :mod:`~mfpose.regressor.crop`: object-centred crops for the orientation sibling.
3. :mod:`~mfpose.regressor.predict`: the frames and images a Regressor sees, its checkpoint,
   :func:`load_regressor` and :func:`predict_poses` (what the evaluation and the tracker use).
4. :mod:`~mfpose.regressor.train`: :func:`train_regressor`, resumable, DDP under torchrun.
5. :mod:`~mfpose.regressor.evaluate`: :func:`evaluate_regressor`: per-split errors beside the mean-pose
   baseline, ``predictions.csv``, plots, ``metrics.json``.

Nothing here reads ground truth (a test checks): the poses it learns and is scored on are the robot's labels.
"""
