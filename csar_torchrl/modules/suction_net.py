"""Suction Q-network: a dense Q map over the heightmap (the paper's "suction net").

Two trunks (colour and depth), concatenated features -> BatchNorm -> ReLU -> Conv1x1 -> bilinear
upsample to the heightmap size. Each output pixel is Q(s, a) for sucking at that pixel.

Input normalisation (done inside :meth:`SuctionNet.forward`, so the net takes the environment's
observations as they are):

- ``color_heightmap`` uint8 ``[..., 3, H, W]`` in 0..255 (float input is taken as already in 0..1):
  ``(c / 255 - mean) / std`` with the ImageNet mean ``(0.485, 0.456, 0.406)`` and std
  ``(0.229, 0.224, 0.225)``.
- ``depth_heightmap`` float ``[..., 1, H, W]``, metres above the table:
  ``(d - depth_mean) / depth_std`` with ``depth_mean=0.01``, ``depth_std=0.03`` (as in VPG, Zeng et
  al. 2018), replicated to 3 channels so that ImageNet ResNet weights fit the depth trunk too.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["SuctionNet", "min_heightmap_size"]

_IMAGENET_MEAN = (0.485, 0.456, 0.406)
_IMAGENET_STD = (0.229, 0.224, 0.225)
_VARIANTS = ("paper", "lite")
#: output stride of the paper variant's ResNet-18 trunks
_PAPER_STRIDE = 32
#: smallest heightmap side SuctionNet builds for
_MIN_SIDE = 8


def min_heightmap_size(variant: str = "paper", *, lite_stride: int = 4,
                       zoom: float | None = None) -> int:
    """The smallest heightmap side a :class:`SuctionNet` of this shape trains on.

    The trunks' coarse map (``floor(side * zoom)`` pixels at the trunks' output stride: 32 for
    ``"paper"``, ``lite_stride`` for ``"lite"``) must have at least 2 cells a side: at 1x1 the
    Q map is one value upsampled to every pixel, and BatchNorm refuses to train on a batch of
    one such map ("Expected more than 1 value per channel"). The net also needs a side >= 8.

    Examples:
        >>> min_heightmap_size("paper"), min_heightmap_size("paper", zoom=1.0)
        (17, 33)
        >>> min_heightmap_size("lite", lite_stride=8), min_heightmap_size("lite", lite_stride=2)
        (9, 8)
    """
    stride = _PAPER_STRIDE if variant == "paper" else int(lite_stride)
    zoom = float(zoom if zoom is not None else (2.0 if variant == "paper" else 1.0))
    # floor(side * zoom) input pixels, ceil(that / stride) cells: > stride pixels for 2 cells
    side = max(_MIN_SIDE, math.ceil((stride + 1) / zoom) - 1)
    while int(side * zoom) <= stride:
        side += 1
    return side


def _resnet18_trunk() -> nn.Sequential:
    """torchvision ResNet-18 without avgpool/fc: 512 channels at stride 32."""
    from torchvision.models import resnet18

    r = resnet18(weights=None)
    return nn.Sequential(
        r.conv1, r.bn1, r.relu, r.maxpool, r.layer1, r.layer2, r.layer3, r.layer4
    )


def _conv_bn_relu(cin: int, cout: int, stride: int) -> list[nn.Module]:
    return [
        nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    ]


def _lite_trunk(width: int, stride: int) -> nn.Sequential:
    """A narrow four-layer conv trunk: ``4 * width`` channels at ``stride`` (1, 2, 4 or 8)."""
    strides = {1: (1, 1, 1, 1), 2: (2, 1, 1, 1), 4: (2, 2, 1, 1), 8: (2, 2, 1, 2)}[stride]
    widths = (3, width, 2 * width, 2 * width, 4 * width)
    layers: list[nn.Module] = []
    for k, s in enumerate(strides):
        layers += _conv_bn_relu(widths[k], widths[k + 1], s)
    return nn.Sequential(*layers)


def _refinement(width: int) -> nn.Sequential:
    """Three 3x3 conv layers over (Q map, depth) at full resolution -> a residual Q map; the
    last (1x1) layer is zero, so the refinement starts as the identity. Its initial weights
    come from a fixed seed (the global RNG is left as it was): agents that grow one on a
    shared pre-trained start all start equal, as consensus assumes."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        layers: list[nn.Module] = []
        for cin in (2, width, width):
            layers += _conv_bn_relu(cin, width, 1)
        out = nn.Conv2d(width, 1, kernel_size=1)
    nn.init.zeros_(out.weight)
    nn.init.zeros_(out.bias)
    return nn.Sequential(*layers, out)


class SuctionNet(nn.Module):
    """Pixel-wise suction Q-network over colour and depth heightmaps.

    ``variant="paper"``: two torchvision ResNet-18 trunks (no avgpool/fc, 512 channels each at
    stride 32) on the heightmaps zoomed 2x (224 -> 448), concatenated 1024 channels ->
    BatchNorm(1024) -> ReLU -> Conv1x1(1024 -> 1) -> bilinear upsample x16 back to 224x224.

    ``variant="lite"``: the same head over two narrow 4-layer conv trunks (``4 * lite_width``
    channels each, stride ``lite_stride``, no zoom) for CPU runs and tests.

    Args:
        variant (str): ``"paper"`` (the default: ``SuctionNet()`` is the paper's 2x ResNet-18
            net, 22.4 M parameters) or ``"lite"`` (pass it explicitly for CPU runs and tests).

    Keyword Args:
        heightmap_size (int or (int, int)): H (and W) of the heightmaps; the Q map has this size.
        zoom (float, optional): input zoom factor; defaults to 2 for ``"paper"``, 1 for ``"lite"``.
        lite_width (int): base width of the lite trunks. Defaults to 16.
        lite_stride (int): output stride of the lite trunks (1, 2, 4 or 8); the Q map is
            upsampled by this factor. Defaults to 4.
        trunk_weights (str or Path, optional): a local file holding a torchvision ResNet-18
            ``state_dict`` (for example the ImageNet weights), loaded into both trunks of the paper
            variant with ``torch.load(weights_only=True)``; the ``fc`` entries are ignored.
        depth_mean (float): depth normalisation mean, metres. Defaults to 0.01.
        depth_std (float): depth normalisation std, metres. Defaults to 0.03.
        channels_last (bool): run the trunks on channels_last (NHWC) activations, which oneDNN
            and cuDNN convolve faster (paper net on this CPU: see docs/performance.md).
            Defaults to True.
        refine_width (int): 0 (the default) or the width of a full-resolution refinement: three
            3x3 conv layers over the upsampled Q map and the depth heightmap (a 7-pixel
            receptive field) add a residual to the map, so that its value can change within
            one heightmap pixel of a top's edge, which the trunks' ``stride`` cannot. Its last
            layer starts at zero (a new net's Q map is the coarse one), the others from a fixed
            seed (every net's refinement starts equal).

    The trunks compute in the dtype of the weights: float32 for the net itself (bf16 under
    ``torch.autocast``), bfloat16 for a bf16 :class:`~csar_torchrl.modules.InferenceCopy`.

    Inputs:
        color_heightmap: ``[*B, 3, H, W]`` uint8 (0..255) or float (0..1).
        depth_heightmap: ``[*B, 1, H, W]`` float, metres above the table.

    Returns:
        The Q map, ``[*B, 1, H, W]`` float32 (also under bf16 compute).

    Examples:
        >>> import torch
        >>> from csar_torchrl.modules import SuctionNet
        >>> net = SuctionNet("lite", heightmap_size=32)
        >>> color = torch.randint(0, 256, (2, 3, 32, 32), dtype=torch.uint8)
        >>> depth = torch.rand(2, 1, 32, 32) * 0.05
        >>> net(color, depth).shape
        torch.Size([2, 1, 32, 32])
    """

    def __init__(
        self,
        variant: str = "paper",
        *,
        heightmap_size: int | Sequence[int] = 224,
        zoom: float | None = None,
        lite_width: int = 16,
        lite_stride: int = 4,
        trunk_weights: str | Path | None = None,
        depth_mean: float = 0.01,
        depth_std: float = 0.03,
        channels_last: bool = True,
        refine_width: int = 0,
    ) -> None:
        super().__init__()
        self.channels_last = bool(channels_last)
        if variant not in _VARIANTS:
            raise ValueError(
                f"SuctionNet variant must be one of {_VARIANTS}, got {variant!r}; use 'paper' for "
                "the ResNet-18 net of the paper or 'lite' for the narrow CPU net."
            )
        if isinstance(heightmap_size, int):
            heightmap_size = (heightmap_size, heightmap_size)
        self.heightmap_size = tuple(int(s) for s in heightmap_size)
        if len(self.heightmap_size) != 2 or min(self.heightmap_size) < 8:
            raise ValueError(
                f"heightmap_size must be an int or (H, W) with H, W >= 8, got {heightmap_size!r}."
            )
        if trunk_weights is not None and variant != "paper":
            raise ValueError(
                "trunk_weights are ResNet-18 weights and only fit variant='paper'; drop "
                "trunk_weights or use the paper variant."
            )
        self.variant = variant
        self.zoom = float(zoom if zoom is not None else (2.0 if variant == "paper" else 1.0))
        if variant == "paper":
            self.color_trunk = _resnet18_trunk()
            self.depth_trunk = _resnet18_trunk()
            channels = 512
        else:
            if lite_stride not in (1, 2, 4, 8):
                raise ValueError(f"lite_stride must be 1, 2, 4 or 8, got {lite_stride}.")
            self.color_trunk = _lite_trunk(lite_width, lite_stride)
            self.depth_trunk = _lite_trunk(lite_width, lite_stride)
            channels = 4 * lite_width
        self.head = nn.Sequential(
            nn.BatchNorm2d(2 * channels),
            nn.ReLU(inplace=True),
            nn.Conv2d(2 * channels, 1, kernel_size=1),
        )
        if int(refine_width) < 0:
            raise ValueError(f"refine_width must be >= 0 (0: no refinement), got {refine_width}.")
        self.refine_width = int(refine_width)
        self.refine = _refinement(self.refine_width) if self.refine_width else None
        self.register_buffer("color_mean", torch.tensor(_IMAGENET_MEAN).view(3, 1, 1))
        self.register_buffer("color_std", torch.tensor(_IMAGENET_STD).view(3, 1, 1))
        self.depth_mean = float(depth_mean)
        self.depth_std = float(depth_std)
        if trunk_weights is not None:
            self.load_trunk_weights(trunk_weights)

    def load_trunk_weights(self, path: str | Path) -> None:
        """Loads a local torchvision ResNet-18 ``state_dict`` into both trunks (paper variant)."""
        path = Path(path)
        if not path.is_file():
            raise ValueError(
                f"trunk_weights file {path} does not exist; download torchvision's "
                "resnet18 ImageNet weights to a local file and pass its path."
            )
        state = torch.load(path, map_location="cpu", weights_only=True)
        # torchvision ResNet names -> index in our Sequential trunk
        names = ["conv1", "bn1", "relu", "maxpool", "layer1", "layer2", "layer3", "layer4"]
        mapped = {}
        for key, value in state.items():
            head, _, rest = key.partition(".")
            if head in names:
                mapped[f"{names.index(head)}.{rest}"] = value
        for trunk in (self.color_trunk, self.depth_trunk):
            missing, _ = trunk.load_state_dict(mapped, strict=False)
            if missing:
                raise ValueError(
                    f"trunk_weights file {path} is not a ResNet-18 state_dict (missing "
                    f"{missing[:3]}...); pass torchvision resnet18 weights."
                )

    def _normalise(self, color: torch.Tensor, depth: torch.Tensor):
        if color.dtype == torch.uint8:
            color = color.float().div_(255.0)
        else:
            color = color.float()
        color = (color - self.color_mean.float()) / self.color_std.float()
        depth = (depth.float() - self.depth_mean) / self.depth_std
        depth = depth.expand(*depth.shape[:-3], 3, *depth.shape[-2:])
        return color, depth

    def _to_compute(self, x: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
        """The trunk input in the weights' dtype (bf16 for a bf16 copy), channels_last."""
        fmt = torch.channels_last if self.channels_last else torch.contiguous_format
        return x.to(dtype=dtype, memory_format=fmt)

    def forward(self, color_heightmap: torch.Tensor, depth_heightmap: torch.Tensor) -> torch.Tensor:
        if color_heightmap.shape[-2:] != self.heightmap_size:
            raise ValueError(
                f"SuctionNet was built for heightmap_size={self.heightmap_size} but got a "
                f"{tuple(color_heightmap.shape[-2:])} heightmap; build the net with the env's "
                "heightmap size."
            )
        batch_shape = color_heightmap.shape[:-3]
        color = color_heightmap.reshape(-1, *color_heightmap.shape[-3:])
        depth = depth_heightmap.reshape(-1, *depth_heightmap.shape[-3:])
        color, depth = self._normalise(color, depth)
        full_depth = depth[:, :1]
        if self.zoom != 1.0:
            color = F.interpolate(color, scale_factor=self.zoom, mode="bilinear",
                                  align_corners=False)
            depth = F.interpolate(depth, scale_factor=self.zoom, mode="bilinear",
                                  align_corners=False)
        # compute in the weights' dtype (a bf16 InferenceCopy runs bf16; under torch.autocast
        # the fp32 weights are cast by autocast), channels_last end to end
        dtype = self.head[-1].weight.dtype
        color, depth = self._to_compute(color, dtype), self._to_compute(depth, dtype)
        feats = torch.cat([self.color_trunk(color), self.depth_trunk(depth)], dim=1)
        q = self.head(feats).float()  # the Q map and the TD target stay float32
        q = F.interpolate(q, size=self.heightmap_size, mode="bilinear", align_corners=False)
        if self.refine is not None:
            x = self._to_compute(torch.cat([q, full_depth], dim=1), dtype)
            q = q + self.refine(x).float()
        return q.reshape(*batch_shape, 1, *self.heightmap_size)
