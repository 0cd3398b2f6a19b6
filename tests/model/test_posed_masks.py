"""The posed Labeler: masks of an object in a static, cluttered scene from the poses and colour alone."""

import numpy as np
import pytest

from mfpose.config import PosedLabelerConfig
from mfpose.data.importers.bop import render_silhouette
from mfpose.labeler.evaluate import iou
from mfpose.model.carve import View
from mfpose.model.figure import look_at
from mfpose.model.posed_masks import posed_masks

SIZE = (120, 160)
K = np.array([[220.0, 0, 80], [0, 220.0, 60], [0, 0, 1]])
RADIUS = 0.07  # the prior: about half the box's longest diagonal (10.8 cm)


def _box(centre, half):
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * half + centre
    faces = np.array(
        [
            [0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
            [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3],
        ]
    )  # fmt: skip
    return corners, faces


def _scene():
    """(parts, object index): the object (a red box) among clutter on a checkerboard floor, world = object frame."""
    rng = np.random.default_rng(0)
    parts = [(*_box([0, 0, 0], [0.03, 0.02, 0.04]), (200, 30, 30))]  # its origin at its centre, as BOP's
    for centre, colour in (([0.09, 0.03, -0.01], (30, 60, 200)), ([-0.05, -0.09, -0.015], (40, 170, 60))):
        parts.append((*_box(centre, [0.025, 0.025, 0.03]), colour))
    tile = 0.025
    for i in range(-10, 10):
        for j in range(-10, 10):
            c = rng.integers(140, 250) if (i + j) % 2 else rng.integers(20, 110)
            c = np.clip(c + rng.integers(-15, 16, 3), 0, 255)  # greys, a little tinted
            v = np.array([[i, j, 0], [i + 1, j, 0], [i + 1, j + 1, 0], [i, j + 1, 0]], float) * tile - [0, 0, 0.04]
            parts.append((v, np.array([[0, 1, 2], [0, 2, 3]]), tuple(int(x) for x in c)))
    return parts


def _render(parts, pose):
    """The floor, then the boxes far to near (painter's algorithm): the image and the object's visible pixels."""
    from mfpose.geometry import quat_to_matrix

    R, t = quat_to_matrix(pose[3:]), pose[:3]
    boxes = [k for k, (_, f, _) in enumerate(parts) if len(f) == 12]
    floor = [k for k in range(len(parts)) if k not in boxes]
    boxes.sort(key=lambda k: -float((parts[k][0].mean(0) @ R.T + t)[2]))
    image = np.full((*SIZE, 3), 128, np.uint8)
    visible = np.zeros(SIZE, bool)
    for k in floor + boxes:
        v, f, colour = parts[k]
        sil = render_silhouette(v, f, pose, K, SIZE) > 0
        image[sil] = colour
        visible = sil if k == 0 else visible & ~sil
    return image, visible


def _views(n=16):
    parts = _scene()
    out = []
    for a in np.linspace(0, 2 * np.pi, n, endpoint=False):
        el = np.radians(35 + 15 * np.sin(3 * a))
        eye = 0.55 * np.array([np.cos(el) * np.cos(a), np.cos(el) * np.sin(a), np.sin(el)])
        pose = look_at(eye)
        image, visible = _render(parts, pose)
        out.append((View(K, pose, np.zeros(SIZE, bool), image), visible))
    return out


@pytest.fixture(scope="module")
def scene_views():
    return _views()


def test_masks_find_the_object_among_static_clutter(scene_views):
    views = [v for v, _ in scene_views]
    truth = [t for _, t in scene_views]
    out = posed_masks(views, PosedLabelerConfig(radius_m=RADIUS, voxel_mm=5.0))
    found = [iou(m, t) for m, t in zip(out.masks, truth)]
    # The prior alone (the projected sphere, at its best scale) takes in the neighbours and the floor.
    yy, xx = np.mgrid[: SIZE[0], : SIZE[1]]
    disc = []
    for v, t in scene_views:
        u, w = (K @ v.pose[:3])[:2] / v.pose[2]
        disc.append(max(iou(np.hypot(xx - u, yy - w) < s * K[0, 0] * RADIUS / v.pose[2], t) for s in (0.5, 0.7, 1)))
    assert np.mean(found) > 0.7, found
    assert np.mean(found) > np.mean(disc)
    # The hull holds the box (6 x 4 x 8 cm) and a visual hull's margin, none of the neighbours.
    box = np.all(np.abs(out.points) <= [0.03, 0.02, 0.04], axis=1)
    assert box.sum() * 0.005**3 > 0.9 * 0.06 * 0.04 * 0.08
    assert len(out.points) * 0.005**3 < 2.5 * 0.06 * 0.04 * 0.08
    for centre in ([0.09, 0.03, -0.01], [-0.05, -0.09, -0.015]):
        assert not np.any(np.all(np.abs(out.points - centre) < 0.02, axis=1))


def test_masks_ignore_the_views_masks_and_need_images(scene_views):
    views = [v for v, _ in scene_views[:6]]
    cfg = PosedLabelerConfig(radius_m=RADIUS, voxel_mm=8.0, iterations=0)
    a = posed_masks(views, cfg).masks
    b = posed_masks([View(v.K, v.pose, ~v.mask, v.image) for v in views], cfg).masks
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    with pytest.raises(ValueError, match="image"):
        posed_masks([View(K, views[0].pose, views[0].mask)], cfg)
