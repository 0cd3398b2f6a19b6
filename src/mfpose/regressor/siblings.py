"""VGGSibs and its variants (thesis §3.5, SPEC §6).

A shared base (VGG16 to pool3, or EfficientNet-Lite0 at stride 8/16; frozen when pretrained) feeds two
sibling branches that share no weights:

- position: fewer conv/pool blocks, more fully connected layers, linear 3-D output;
- orientation: twice the conv/pool blocks, then batch-norm -> FC(4) -> tanh -> L2 normalisation
  (``rotation_head="quat"``, the thesis), or a 6-D (Gram-Schmidt, Zhou 2019) or 9-D (SVD, Levinson
  2020) head whose rotation matrix is returned as a quaternion.

Both use batch-norm and dropout (keep 0.75). Adaptive pooling makes the model input-size agnostic.
With ``heads > 1`` each sibling is an ensemble (:class:`SiblingEnsemble`) of that many copies on the
one base, each from its own initialisation; the pose is their mean.
Positions are predicted in the units of the training labels after standardisation; the caller keeps
the mean and scale (see :mod:`mfpose.regressor.train`).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

ROTATION_HEADS = ("quat", "6d", "9d")
DROPOUT = 0.25  # the thesis' keep probability 0.75


def _conv_block(c_in: int, c_out: int, n_convs: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(n_convs):
        layers += [
            nn.Conv2d(c_in if i == 0 else c_out, c_out, 3, padding=1, bias=False),
            nn.BatchNorm2d(c_out),
            nn.ReLU(inplace=True),
        ]
    layers.append(nn.MaxPool2d(2, ceil_mode=True))
    return nn.Sequential(*layers)


class PositionSibling(nn.Module):
    """One conv/pool block, then four FC layers to a linear ``(B, 3)`` position."""

    def __init__(
        self,
        in_channels: int,
        width: int = 128,
        grid: tuple[int, int] = (4, 6),
        fc: int = 512,
        dropout: float = DROPOUT,
    ):
        super().__init__()
        self.features = nn.Sequential(_conv_block(in_channels, width, 2), nn.AdaptiveAvgPool2d(grid), nn.Flatten())
        n = width * grid[0] * grid[1]
        self.head = nn.Sequential(
            nn.Linear(n, fc),
            nn.BatchNorm1d(fc),
            nn.ReLU(inplace=True),
            nn.Dropout(dropout),
            nn.Linear(fc, fc // 2),
            nn.BatchNorm1d(fc // 2),
            nn.ReLU(inplace=True),
            nn.Dropout(dropout),
            nn.Linear(fc // 2, fc // 4),
            nn.ReLU(inplace=True),
            nn.Linear(fc // 4, 3),
        )

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(f))


class OrientationSibling(nn.Module):
    """Two conv/pool blocks (twice the position sibling's), then FC and the rotation head -> ``(B, 4)``."""

    def __init__(
        self,
        in_channels: int,
        width: int = 128,
        grid: tuple[int, int] = (2, 3),
        fc: int = 256,
        rotation_head: str = "quat",
        dropout: float = DROPOUT,
    ):
        super().__init__()
        if rotation_head not in ROTATION_HEADS:
            raise ValueError(f"unknown rotation head {rotation_head!r}; choose from {', '.join(ROTATION_HEADS)}")
        self.rotation_head = rotation_head
        self.features = nn.Sequential(
            _conv_block(in_channels, width, 2),
            _conv_block(width, 2 * width, 2),
            nn.AdaptiveAvgPool2d(grid),
            nn.Flatten(),
        )
        n = 2 * width * grid[0] * grid[1]
        out = {"quat": 4, "6d": 6, "9d": 9}[rotation_head]
        self.head = nn.Sequential(
            nn.Linear(n, fc),
            nn.BatchNorm1d(fc),
            nn.ReLU(inplace=True),
            nn.Dropout(dropout),
            nn.BatchNorm1d(fc),
            nn.Linear(fc, out),
        )

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        z = self.head(self.features(f))
        return rotation_from_head(z, self.rotation_head)

    @torch.no_grad()
    def start_at(self, q: torch.Tensor, weight_scale: float = 0.1) -> None:
        """Make the head's initial output the rotation ``q`` (4,) xyzw, e.g. the training mean.

        From a random start the geodesic (QuatDif) loss fits poorly: predictions scattered over the
        sphere meet the ``|w|`` fold of the sign-invariant angle and get stuck (mug, cpu profile: train
        20.9° vs 4.1° started at the mean). The last layer's bias encodes ``q`` and its weights shrink,
        so training begins at the mean-pose baseline and learns the deviations from it.
        """
        import roma

        q = F.normalize(q.detach().float().reshape(4), dim=0)
        if self.rotation_head == "quat":
            bias = torch.atanh(0.9 * q)  # tanh(bias) ∝ q, away from tanh's flat ends
        else:
            R = roma.unitquat_to_rotmat(q)
            bias = R[:, :2].reshape(6) if self.rotation_head == "6d" else R.reshape(9)
        last = self.head[-1]
        last.weight.mul_(weight_scale)
        last.bias.copy_(bias)


def rotation_from_head(z: torch.Tensor, head: str) -> torch.Tensor:
    """Unit xyzw quaternions ``(B, 4)`` from a head's raw output ``(B, 4 | 6 | 9)``."""
    import roma

    if head == "quat":
        return F.normalize(torch.tanh(z), dim=-1, eps=1e-8)
    if head == "6d":
        R = roma.special_gramschmidt(z.view(-1, 3, 2))
    else:
        R = roma.special_procrustes(z.view(-1, 3, 3))
    return roma.rotmat_to_unitquat(R)


class SiblingEnsemble(nn.Module):
    """``heads`` copies of a sibling, each from its own initialisation (a deep ensemble sharing the
    base). Training: their outputs stacked ``(heads, B, D)``, each fitted on its own, from the same
    features ``(B, C, h, w)`` or each from its own batch ``(heads, B, C, h, w)``; eval: their mean
    ``(B, D)``, for quaternions (``rotation``) sign-aligned to the first head and renormalised (the
    chordal mean, exact for equal rotations).

    >>> e = SiblingEnsemble(lambda: nn.Linear(2, 4), 3, rotation=True).eval()
    >>> q = e(torch.rand(5, 2)); q.shape, bool(torch.allclose(q.norm(dim=-1), torch.ones(5)))
    (torch.Size([5, 4]), True)
    """

    def __init__(self, make, heads: int, rotation: bool = False):
        super().__init__()
        self.members = nn.ModuleList(make() for _ in range(heads))
        self.rotation = rotation

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        own = f.dim() == 5  # a batch per head
        out = torch.stack([m(f[i] if own else f) for i, m in enumerate(self.members)])
        if self.training:
            return out
        if not self.rotation:
            return out.mean(0)
        sign = torch.where((out * out[:1]).sum(-1, keepdim=True) < 0, -1.0, 1.0)
        return F.normalize((out * sign).sum(0), dim=-1, eps=1e-8)

    def start_at(self, q: torch.Tensor, weight_scale: float = 0.1) -> None:
        for m in self.members:
            m.start_at(q, weight_scale)


class VGGSibs(nn.Module):
    """Shared base + position and orientation siblings.

    ``forward(images)`` gives ``(position (B, 3), quaternion (B, 4))``; in training, a second,
    spatially augmented copy of the images feeds the orientation sibling (``images_ori``); at inference
    one pass through the base feeds both.

    >>> from mfpose.backbones import load_backbone
    >>> m = VGGSibs(load_backbone("efficientnet_lite0", "stride16", pretrained=False)).eval()
    >>> [t.shape for t in m(torch.rand(2, 3, 64, 96))]
    [torch.Size([2, 3]), torch.Size([2, 4])]
    """

    def __init__(
        self,
        base: nn.Module,
        rotation_head: str = "quat",
        width: int = 128,
        dropout: float = DROPOUT,
        orientation_end: str | None = None,
        heads: int = 1,
    ):
        super().__init__()
        self.base = base
        self.orientation_end = orientation_end  # None: both siblings read the base's last layer
        position = lambda: PositionSibling(base.channels, width, dropout=dropout)  # noqa: E731
        orientation = lambda: OrientationSibling(  # noqa: E731
            base.channels_at(orientation_end), width, rotation_head=rotation_head, dropout=dropout
        )
        if heads == 1:  # the thesis' model, and its checkpoints' parameter names
            self.position, self.orientation = position(), orientation()
        else:
            self.position = SiblingEnsemble(position, heads)
            self.orientation = SiblingEnsemble(orientation, heads, rotation=True)

    def orientation_features(self, images: torch.Tensor) -> torch.Tensor:
        return self.base(images, self.orientation_end)

    def forward(self, images: torch.Tensor, images_ori: torch.Tensor | None = None):
        f = self.base(images)
        if images_ori is None and self.orientation_end is None:
            return self.forward_features(f, f)
        return self.forward_features(f, self.orientation_features(images if images_ori is None else images_ori))

    def forward_features(self, f_pos: torch.Tensor, f_ori: torch.Tensor):
        return self.position(f_pos), self.orientation(f_ori)


class UnifiedRegressor(nn.Module):
    """The thesis' preliminary model (ablation): base, one conv, six FC layers to a shared 7-D output."""

    def __init__(self, base: nn.Module, width: int = 128, fc: int = 512, dropout: float = DROPOUT):
        super().__init__()
        self.base = base
        self.orientation_end = None
        self.features = nn.Sequential(
            nn.Conv2d(base.channels, width, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.AdaptiveAvgPool2d((4, 6)),
            nn.Flatten(),
        )
        dims = [width * 24, fc, fc, fc // 2, fc // 2, fc // 4]
        layers: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:]):
            layers += [nn.Linear(a, b), nn.ReLU(inplace=True), nn.Dropout(dropout)]
        self.head = nn.Sequential(*layers, nn.Linear(dims[-1], 7))

    def orientation_features(self, images: torch.Tensor) -> torch.Tensor:
        return self.base(images)

    def forward(self, images: torch.Tensor, images_ori: torch.Tensor | None = None):
        return self.forward_features(self.base(images), None)

    def forward_features(self, f_pos: torch.Tensor, f_ori: torch.Tensor | None):
        z = self.head(self.features(f_pos))
        return z[:, :3], F.normalize(z[:, 3:], dim=-1, eps=1e-8)


ARCHITECTURES = ("vggsibs", "unified")
