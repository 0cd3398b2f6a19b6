"""The augmentations of the three trainers (thesis §4.3): colour; random scale + pad-crop + mirror; pasting;
the label-exact turn of the camera (:func:`turn_camera`: a roll, pan or tilt) and the object moved along
its ray (:func:`move_along_ray`, to first order); what real photographs have that the simulator's
renders do not (:func:`camera_effects`: blur, noise, JPEG, lighting; :func:`paste_occluders`); and the
object cut out and pasted elsewhere in another frame (:func:`paste_objects`, copy-paste).

Images are float tensors in ``[0, 1]``, ``(B, 3, H, W)``. Every random transform takes a
``torch.Generator`` so that a run is reproducible from its seed, and a resumed run continues the
same sequence of draws.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def colour_jitter(
    x: torch.Tensor,
    gen: torch.Generator,
    brightness: float = 0.25,
    contrast: float = 0.25,
    saturation: float = 0.25,
    hue: float = 0.04,
) -> torch.Tensor:
    """Random brightness, contrast, saturation and hue per image (thesis §4.3.3), ``(B, 3, H, W)``."""
    from torchvision.transforms.v2 import functional as TF

    out = []
    for img in x:
        r = torch.rand(4, generator=gen) * 2 - 1
        img = TF.adjust_brightness(img, 1 + brightness * r[0].item())
        img = TF.adjust_contrast(img, 1 + contrast * r[1].item())
        img = TF.adjust_saturation(img, 1 + saturation * r[2].item())
        img = TF.adjust_hue(img, hue * r[3].item())
        out.append(img.clamp(0, 1))
    return torch.stack(out) if out else x


def scale_pad_crop(
    images: torch.Tensor,
    gen: torch.Generator,
    scale: tuple[float, float],
    pad: float,
    fill: float = 0.5,
    mirror: bool = False,
    masks: torch.Tensor | None = None,
    antialias: bool = False,
    centre_shrunk: bool = False,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Random scale in ``scale``, pad and crop back to ``(H, W)`` at a random place, random mirror.

    ``images`` ``(B, 3, H, W)`` float; ``masks`` ``(B, H, W)`` class indices move with them (resized
    nearest, padded with 0). Padding adds ``pad`` of the size on each side and is ``fill``: mid-grey
    reads as "nothing" to a normalised backbone, black matches segmented images. A shrunken image may
    land anywhere in the frame (give or take ``pad``), or with ``centre_shrunk`` only ``pad`` away from
    the centre (the Regressor's orientation view). ``antialias`` low-pass filters when shrinking.
    Returns ``(images, masks)`` (``masks`` ``None`` without them), the images in ``[0, 1]``.
    """
    _, _, h, w = images.shape
    ph, pw = round(pad * h), round(pad * w)
    xs, ys = [], []
    for i in range(len(images)):
        s = scale[0] + (scale[1] - scale[0]) * float(torch.rand((), generator=gen))
        sh, sw = max(8, round(h * s)), max(8, round(w * s))
        if centre_shrunk:  # a canvas of the larger of both sizes plus the padding, the image in its centre
            ch, cw = max(sh, h) + 2 * ph, max(sw, w) + 2 * pw
            top, left = (ch - sh) // 2, (cw - sw) // 2
            pads = (left, cw - sw - left, top, ch - sh - top)
        else:  # enough padding that the crop may hold any part of the image
            pad_h, pad_w = max(ph, h - sh + ph), max(pw, w - sw + pw)
            pads = (pad_w, pad_w, pad_h, pad_h)
        img = F.interpolate(images[i : i + 1], size=(sh, sw), mode="bilinear", align_corners=False, antialias=antialias)
        img = F.pad(img, pads, value=fill)
        y0 = int(torch.randint(0, img.shape[-2] - h + 1, (), generator=gen))
        x0 = int(torch.randint(0, img.shape[-1] - w + 1, (), generator=gen))
        flip = mirror and float(torch.rand((), generator=gen)) < 0.5
        img = img[0, :, y0 : y0 + h, x0 : x0 + w]
        xs.append(img.flip(-1) if flip else img)
        if masks is not None:
            m = F.interpolate(masks[i : i + 1, None].float(), size=(sh, sw), mode="nearest")
            m = F.pad(m, pads, value=0)[0, 0, y0 : y0 + h, x0 : x0 + w].long()
            ys.append(m.flip(-1) if flip else m)
    return torch.stack(xs), (torch.stack(ys) if masks is not None else None)


def paste_on_backgrounds(
    images: torch.Tensor, masks: torch.Tensor, backgrounds: list[torch.Tensor], gen: torch.Generator
) -> torch.Tensor:
    """Objects pasted on photos: ``images * masks + crop * (1 - masks)``, ``(B, 3, H, W)``.

    ``masks`` ``(B, 1, H, W)`` in ``[0, 1]``; each crop is a random window of a random photo of
    ``backgrounds`` (``(3, h, w)`` each, at least the image size), 1 to 2 times the image size (a
    random zoom), resized to it and mirrored at random.
    """
    b, _, h, w = images.shape
    crops = torch.empty_like(images)
    for i in range(b):
        photo = backgrounds[int(torch.randint(0, len(backgrounds), (1,), generator=gen))]
        z = 1 + torch.rand(1, generator=gen).item()
        ch, cw = min(photo.shape[1], round(h * z)), min(photo.shape[2], round(w * z))
        y0 = int(torch.randint(0, photo.shape[1] - ch + 1, (1,), generator=gen))
        x0 = int(torch.randint(0, photo.shape[2] - cw + 1, (1,), generator=gen))
        crop = F.interpolate(
            photo[None, :, y0 : y0 + ch, x0 : x0 + cw], size=(h, w), mode="bilinear", align_corners=False
        )[0]
        crops[i] = crop.flip(-1) if torch.rand(1, generator=gen).item() < 0.5 else crop
    return images * masks + crops * (1 - masks)


def random_camera_turns(n: int, gen: torch.Generator, roll_deg: float, pan_tilt_deg: float = 0.0) -> torch.Tensor:
    """``n`` rotations of the camera ``(n, 4)`` (xyzw): a roll about its optical axis by up to ``roll_deg``,
    then a tilt about its x and a pan about its y axis by up to ``pan_tilt_deg`` each, uniform both ways.

    >>> random_camera_turns(3, torch.Generator().manual_seed(0), 0.0).tolist()[0]
    [0.0, 0.0, 0.0, 1.0]
    """
    import numpy as np

    from mfpose.geometry import quat_multiply, rotvec_to_quat

    limits = torch.tensor([pan_tilt_deg, pan_tilt_deg, roll_deg], dtype=torch.float64)
    angles = torch.deg2rad((torch.rand(n, 3, generator=gen, dtype=torch.float64) * 2 - 1) * limits).numpy()
    tilt, pan, roll = (torch.from_numpy(rotvec_to_quat(angles[:, [i]] * np.eye(3)[i])) for i in range(3))
    return quat_multiply(pan, quat_multiply(tilt, roll))  # roll, then tilt, then pan


def turn_camera(
    images: torch.Tensor,
    labels: torch.Tensor,
    label_to_camera: torch.Tensor,
    K,
    turns: torch.Tensor,
    fill: float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Images as a camera turned about its centre by ``turns`` would have seen them, and their labels, exactly.

    A camera that turns about its centre sees no new parallax: every point of the scene moves by ``R``
    in the camera frame and every pixel by the homography ``K R K⁻¹`` (any pinhole ``K``, square pixels
    or not). A roll (``R`` about the optical axis) turns the image about the principal point; a pan or
    tilt moves the object across it and foreshortens it as that camera would. The object's pose in the
    camera ``A ∘ L`` (``A = label_to_camera = inverse(camera_to_robot) ∘ O``, ``L`` the label) becomes
    ``R ∘ A ∘ L``, so the label becomes ``A⁻¹ ∘ R ∘ A ∘ L``. (A mirrored image is *not* exact: it is the
    view of a mirrored object, a rotation of none.) Lens distortion is not modelled.

    ``images`` ``(B, 3, H, W)`` in ``[0, 1]``; ``labels`` and ``label_to_camera`` ``(B, 7)``; ``K`` the
    intrinsics ``(3, 3)`` at this ``H x W`` (pixel centres at integer coordinates); ``turns`` ``(B, 4)``
    (:func:`random_camera_turns`); what no pixel maps to is filled with ``fill``. Returns
    ``(images, labels)``.

    >>> L = torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]]); A = torch.tensor([[0.0, 0.0, 1.0, 0, 0, 0, 1]])
    >>> K = [[10.0, 0, 4], [0, 10.0, 4], [0, 0, 1]]
    >>> quarter = torch.tensor([[0.0, 0.0, 0.7071068, 0.7071068]])  # a quarter turn about the optical axis
    >>> _, L2 = turn_camera(torch.zeros(1, 3, 8, 8), L, A, K, quarter)
    >>> [round(float(v), 3) for v in L2[0]]
    [0.0, 0.0, 0.0, 0.0, 0.0, 0.707, 0.707]
    """
    from mfpose.geometry import pose_compose, pose_inverse, quat_to_matrix

    if turns.shape != (len(images), 4):
        raise ValueError(f"turns must be (B, 4) quaternions for B = {len(images)} images, got {tuple(turns.shape)}")
    K = torch.as_tensor(K, dtype=torch.float64)
    # each output pixel p' samples the source pixel K Rᵀ K⁻¹ p'
    out = _warp(images, K @ quat_to_matrix(turns.double()).transpose(1, 2) @ torch.linalg.inv(K), fill)
    R = torch.zeros(len(images), 7, dtype=torch.float64)
    R[:, 3:] = turns.double()
    A = label_to_camera.double()
    new = pose_compose(pose_inverse(A), pose_compose(R, pose_compose(A, labels.double())))
    return out, new.to(labels.dtype)


def random_zooms(n: int, gen: torch.Generator, zoom: float) -> torch.Tensor:
    """``n`` factors ``(n,)`` log-uniform in ``[1 / (1 + zoom), 1 + zoom]``."""
    return torch.exp(
        (torch.rand(n, generator=gen, dtype=torch.float64) * 2 - 1) * float(torch.log1p(torch.tensor(zoom)))
    )


def move_along_ray(
    images: torch.Tensor,
    labels: torch.Tensor,
    label_to_camera: torch.Tensor,
    K,
    scales: torch.Tensor,
    fill: float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Images as if each object were ``s`` times nearer along its viewing ray, and their labels; to first order.

    Moved along the ray through its origin, an object stays on that ray's pixel and its image grows by
    ``s`` about it; its rotation in the camera does not change, its position becomes ``p / s``. That
    holds to first order in the object's depth extent over its distance (weak perspective within the
    object: 0.2 m deep, 0.8 m away and ``s`` 1.2, the relative sizes of its near and far parts are off
    by about 5 %), and the background grows with it; so unlike :func:`turn_camera` this is
    not exact, and the range should stay small.

    ``images`` ``(B, 3, H, W)``; ``labels`` and ``label_to_camera`` ``(B, 7)``; ``K`` ``(3, 3)`` at this
    ``H x W``; ``scales`` ``(B,)`` (:func:`random_zooms`). Returns ``(images, labels)``.

    >>> L = torch.tensor([[0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]]); A = torch.tensor([[0.0, 0.0, 1.0, 0, 0, 0, 1]])
    >>> K = [[10.0, 0, 4], [0, 10.0, 4], [0, 0, 1]]
    >>> _, L2 = move_along_ray(torch.zeros(1, 3, 8, 8), L, A, K, torch.tensor([2.0]))
    >>> [round(float(v), 3) for v in L2[0, :3]]  # (0.1, 0, 1) in the camera, halved; back in the label frame
    [0.05, 0.0, -0.5]
    """
    from mfpose.geometry import pose_compose, pose_inverse, project_points

    if scales.shape != (len(images),) or (scales <= 0).any():
        raise ValueError(
            f"scales must be (B,) positive factors for B = {len(images)} images, got {tuple(scales.shape)}"
        )
    K = torch.as_tensor(K, dtype=torch.float64)
    A = label_to_camera.double()
    in_camera = pose_compose(A, labels.double())
    centre = torch.from_numpy(project_points(in_camera[:, :3].numpy(), K.numpy()))
    s = scales.double()
    # each output pixel p' samples the source pixel centre + (p' - centre) / s
    to_source = torch.zeros(len(images), 3, 3, dtype=torch.float64)
    to_source[:, 0, 0] = to_source[:, 1, 1] = 1 / s
    to_source[:, :2, 2] = centre * (1 - 1 / s)[:, None]
    to_source[:, 2, 2] = 1
    moved = in_camera.clone()
    moved[:, :3] = in_camera[:, :3] / s[:, None]
    return _warp(images, to_source, fill), pose_compose(pose_inverse(A), moved).to(labels.dtype)


def _warp(images: torch.Tensor, to_source: torch.Tensor, fill: float) -> torch.Tensor:
    """``images`` ``(B, 3, H, W)`` resampled (bilinear) where the homographies ``to_source`` ``(B, 3, 3)`` send
    each output pixel (centres at integer coordinates); what falls outside, or behind the camera, is ``fill``."""
    b, _, h, w = images.shape
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    src = torch.einsum("bij,nj->bni", to_source, torch.stack([u, v, torch.ones_like(u)], -1).reshape(-1, 3))
    ahead = src[..., 2:] > 1e-9
    uv = torch.where(ahead, src[..., :2] / src[..., 2:].clamp(min=1e-9), torch.full_like(src[..., :2], -1e6))
    grid = ((2 * uv + 1) / torch.tensor([w, h], dtype=torch.float64) - 1).reshape(b, h, w, 2).to(images.dtype)
    # the image and a channel of ones in one sample: the ones say how much of each pixel came from the image
    sampled = F.grid_sample(torch.cat([images, torch.ones_like(images[:, :1])], 1), grid, align_corners=False)
    return sampled[:, :-1] + fill * (1 - sampled[:, -1:])


BLUR_SIGMA_PX = (0.3, 1.5)  # motion and focus blur of a hand-held 640x480 camera, at the network's input
NOISE_STD = (0.005, 0.03)
JPEG_QUALITY = (30, 95)
GAMMA = (0.7, 1.4)  # exposure and lighting beyond the colour jitter's brightness


def camera_effects(x: torch.Tensor, gen: torch.Generator, p: float) -> torch.Tensor:
    """Each of Gaussian blur, sensor noise, JPEG compression and a gamma (lighting) change, applied to each
    image with probability ``p``, at a random strength (the ranges above). ``(B, 3, H, W)`` in ``[0, 1]``.

    >>> g = torch.Generator().manual_seed(0)
    >>> x = torch.rand(2, 3, 16, 16)
    >>> bool(torch.equal(camera_effects(x, g, 0.0), x)), camera_effects(x, g, 1.0).shape
    (True, torch.Size([2, 3, 16, 16]))
    """
    import cv2
    import numpy as np
    from torchvision.transforms.v2 import functional as TF

    if p <= 0:
        return x

    def draw(lo_hi):
        return lo_hi[0] + (lo_hi[1] - lo_hi[0]) * float(torch.rand((), generator=gen))

    out = []
    for img in x:
        on = torch.rand(4, generator=gen) < p
        if on[0]:
            sigma = draw(BLUR_SIGMA_PX)
            img = TF.gaussian_blur(img, [2 * round(2.5 * sigma) + 1] * 2, [sigma, sigma])
        if on[1]:
            img = img + torch.randn(img.shape, generator=gen) * draw(NOISE_STD)
        if on[2]:
            u8 = (img.clamp(0, 1) * 255).round().to(torch.uint8).permute(1, 2, 0).contiguous().numpy()
            _, jpeg = cv2.imencode(".jpg", u8, [cv2.IMWRITE_JPEG_QUALITY, round(draw(JPEG_QUALITY))])
            decoded = cv2.imdecode(np.asarray(jpeg), cv2.IMREAD_UNCHANGED).reshape(u8.shape)  # channel order kept
            img = torch.from_numpy(decoded).permute(2, 0, 1).float() / 255
        if on[3]:
            img = img.clamp(0, 1) ** draw(GAMMA)
        out.append(img.clamp(0, 1))
    return torch.stack(out) if out else x


def paste_occluders(
    x: torch.Tensor,
    gen: torch.Generator,
    count: int,
    centres: torch.Tensor | None = None,
    size: tuple[float, float] = (0.1, 0.3),
) -> tuple[torch.Tensor, torch.Tensor]:
    """Up to ``count`` rectangles cut from other images of the batch (the clutter of a real scene) pasted
    on each image, each with probability 1/2, of ``size`` (a fraction of the shorter side) each way.
    ``centres`` ``(B, 2)`` (x, y pixels): where to centre them, e.g. the object's projection, give or take
    half their size; ``None``: anywhere. Returns the images and the occluded pixels ``(B, H, W)`` bool
    (what a Segmenter's labels must turn to background).

    >>> g = torch.Generator().manual_seed(0)
    >>> x = torch.stack([torch.zeros(3, 32, 32), torch.ones(3, 32, 32)])
    >>> y, hidden = paste_occluders(x, g, 3)
    >>> bool(torch.equal(y[0][:, hidden[0]], torch.ones_like(y[0][:, hidden[0]])))  # image 1's pixels
    True
    """
    b, _, h, w = x.shape
    out, hidden = x.clone(), torch.zeros(b, h, w, dtype=torch.bool)
    if count <= 0 or b < 2:
        return out, hidden
    side = min(h, w)
    for i in range(b):
        for _ in range(count):
            if float(torch.rand((), generator=gen)) < 0.5:
                continue
            src = (i + 1 + int(torch.randint(0, b - 1, (), generator=gen))) % b
            r = torch.rand(4, generator=gen)
            ph = max(2, round(side * (size[0] + (size[1] - size[0]) * float(r[0]))))
            pw = max(2, round(side * (size[0] + (size[1] - size[0]) * float(r[1]))))
            ph, pw = min(ph, h), min(pw, w)
            sy, sx = (
                int(torch.randint(0, h - ph + 1, (), generator=gen)),
                int(torch.randint(0, w - pw + 1, (), generator=gen)),
            )
            if centres is None:
                cy, cx = float(r[2]) * h, float(r[3]) * w
            else:
                cx = float(centres[i, 0]) + (float(r[3]) - 0.5) * pw
                cy = float(centres[i, 1]) + (float(r[2]) - 0.5) * ph
            y0 = int(min(max(round(cy - ph / 2), 0), h - ph))
            x0 = int(min(max(round(cx - pw / 2), 0), w - pw))
            out[i, :, y0 : y0 + ph, x0 : x0 + pw] = x[src, :, sy : sy + ph, sx : sx + pw]
            hidden[i, y0 : y0 + ph, x0 : x0 + pw] = True
    return out, hidden


def paste_objects(
    x: torch.Tensor,
    labels: torch.Tensor,
    gen: torch.Generator,
    p: float,
    scale: tuple[float, float] = (0.7, 1.3),
) -> tuple[torch.Tensor, torch.Tensor]:
    """Copy-paste (Ghiasi et al., CVPR 2021): with probability ``p`` each image gets the objects of another
    image of the batch that holds some, cut out by its labels, scaled by a factor in ``scale``, mirrored at
    random and pasted at a random place where they fit; the labels follow. The same object then appears in
    surroundings and at places in the frame it was never photographed in, so that a Segmenter trained on
    a few frames of one scene cannot learn the scene instead of the object.
    ``x`` ``(B, 3, H, W)`` float, ``labels`` ``(B, H, W)`` class indices (0: background). Returns both
    (new tensors; with ``p`` 0 the inputs themselves, and no random draw).

    >>> g = torch.Generator().manual_seed(0)
    >>> x, y = torch.zeros(2, 3, 32, 32), torch.zeros(2, 32, 32, dtype=torch.long)
    >>> x[1, :, 4:12, 4:12], y[1, 4:12, 4:12] = 1.0, 2
    >>> px, py = paste_objects(x, y, g, 1.0)
    >>> bool((py[0] == 2).any()), bool(torch.allclose(px[0][:, py[0] == 2], torch.tensor(1.0)))
    (True, True)
    """
    if p <= 0:
        return x, labels
    b, _, h, w = x.shape
    out, out_labels = x.clone(), labels.clone()
    holders = (labels > 0).flatten(1).any(1)
    for i in range(b):
        others = [j for j in range(b) if j != i and holders[j]]
        if not others or float(torch.rand((), generator=gen)) >= p:
            continue
        src = others[int(torch.randint(0, len(others), (), generator=gen))]
        s = scale[0] + (scale[1] - scale[0]) * float(torch.rand((), generator=gen))
        flip = float(torch.rand((), generator=gen)) < 0.5
        ys, xs = torch.nonzero(labels[src] > 0, as_tuple=True)
        y0, y1, x0, x1 = int(ys.min()), int(ys.max()) + 1, int(xs.min()), int(xs.max()) + 1
        ph, pw = min(h, max(1, round((y1 - y0) * s))), min(w, max(1, round((x1 - x0) * s)))
        patch = F.interpolate(x[src : src + 1, :, y0:y1, x0:x1], size=(ph, pw), mode="bilinear", align_corners=False)
        cut = F.interpolate(labels[src, None, None, y0:y1, x0:x1].float(), size=(ph, pw), mode="nearest")
        patch, cut = patch[0], cut[0, 0].long()
        if flip:
            patch, cut = patch.flip(-1), cut.flip(-1)
        ty = int(torch.randint(0, h - ph + 1, (), generator=gen))
        tx = int(torch.randint(0, w - pw + 1, (), generator=gen))
        on = cut > 0
        region, region_labels = out[i, :, ty : ty + ph, tx : tx + pw], out_labels[i, ty : ty + ph, tx : tx + pw]
        region[:, on] = patch[:, on]
        region_labels[on] = cut[on]
    return out, out_labels


__all__ = [
    "colour_jitter",
    "scale_pad_crop",
    "paste_on_backgrounds",
    "random_camera_turns",
    "turn_camera",
    "random_zooms",
    "move_along_ray",
    "camera_effects",
    "paste_occluders",
    "paste_objects",
]
