"""The one scale / pad-crop / mirror augmentation of the three trainers."""

import torch

from mfpose.data.augment import scale_pad_crop


def test_a_shrunken_image_lands_anywhere_or_stays_centred():
    images = torch.ones(64, 3, 40, 60)  # white on the fill: where each copy landed shows
    free, _ = scale_pad_crop(images, torch.Generator().manual_seed(0), (0.5, 0.5), 0.0, fill=0.0)
    centred, _ = scale_pad_crop(images, torch.Generator().manual_seed(0), (0.5, 0.5), 0.0, fill=0.0, centre_shrunk=True)
    assert free.shape == centred.shape == images.shape
    assert (centred[:, :, 10:30, 15:45] == 1).all() and centred.sum() == 64 * 3 * 20 * 30  # exactly in the middle
    rows = (free[:, 0].amax(2) > 0).float().argmax(1)
    assert (free.flatten(1).sum(1) == 3 * 20 * 30).all() and rows.min() == 0 and rows.max() == 20  # anywhere


def test_masks_move_with_their_images_and_the_draws_are_seeded():
    masks = torch.zeros(8, 40, 60, dtype=torch.long)
    masks[:, 10:20, 5:25] = 1
    images = masks[:, None].float().expand(-1, 3, -1, -1)
    x, y = scale_pad_crop(images, torch.Generator().manual_seed(1), (0.7, 1.3), 0.2, 0.0, mirror=True, masks=masks)
    assert ((x[:, 0] > 0.5).long() == y).float().mean() > 0.98  # bilinear and nearest differ on edges
    x2, y2 = scale_pad_crop(images, torch.Generator().manual_seed(1), (0.7, 1.3), 0.2, 0.0, mirror=True, masks=masks)
    assert torch.equal(x, x2) and torch.equal(y, y2)
