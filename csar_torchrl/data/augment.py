"""Random flips and quarter turns of replayed transitions (the dihedral group D4 of the square).

A suction Q-map over a top-down heightmap is equivariant to rotating or mirroring the scene:
turning the heightmap by 90 degrees turns the Q-map with it (gravity, the vertical cup and the
seal do not care about the workspace's orientation). Training on a random one of the 8 symmetries
of each replayed transition shows the network 8x the scenes for the same robot time. Pixel
observations of the state and of ``"next"`` (and a ``"reward_map"`` ``[H, W]``) get the same
transform, and the executed pixel (``"action"``, a flat index into the ``H x W`` heightmap) is
moved to where that pixel lands, so the TD target (a max over the next Q-map) is unchanged.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

__all__ = ["RandomD4", "d4_transform"]

PIXEL_KEYS = ("color_heightmap", "depth_heightmap", ("next", "color_heightmap"),
              ("next", "depth_heightmap"), "reward_map")
MASK_KEYS = ("action_mask", ("next", "action_mask"))


def d4_transform(x: torch.Tensor, k: int, flip: bool) -> torch.Tensor:
    """Mirrors the last axis (if ``flip``) then turns by ``k`` quarter turns over the last two.

    Examples:
        >>> x = torch.arange(4).view(2, 2)
        >>> d4_transform(x, 1, False).tolist()
        [[1, 3], [0, 2]]
        >>> d4_transform(x, 0, True).tolist()
        [[1, 0], [3, 2]]
    """
    if flip:
        x = x.flip(-1)
    return torch.rot90(x, k, dims=(-2, -1)) if k % 4 else x


class RandomD4:
    """Applies an independent random element of D4 to every transition of a batch.

    Args:
        height, width (int): heightmap size; quarter turns need a square map (a non-square one
            gets only the half turn and the flips).

    Keyword Args:
        generator (torch.Generator, optional): source of the random draws (seeded runs pass
            their own, so a resumed run draws the same symmetries).

    Examples:
        >>> from tensordict import TensorDict
        >>> depth = torch.zeros(2, 1, 4, 4)
        >>> depth[:, 0, 0, 3] = 1.0                      # a tall pixel at row 0, column 3
        >>> td = TensorDict(depth_heightmap=depth, action=torch.tensor([3, 3]), batch_size=[2])
        >>> out = RandomD4(4, 4, generator=torch.Generator().manual_seed(0))(td)
        >>> flat = out["depth_heightmap"].flatten(1)
        >>> bool((flat.gather(1, out["action"][:, None]) == 1).all())   # still on the tall pixel
        True
    """

    def __init__(self, height: int, width: int, *, generator: torch.Generator | None = None
                 ) -> None:
        self.height, self.width = int(height), int(width)
        self.generator = generator
        self._square = self.height == self.width
        grid = torch.arange(self.height * self.width).view(self.height, self.width)
        # gather[g][new flat index] = old flat index under element g; inverse: old -> new
        self._gather = torch.stack([d4_transform(grid, *self._element(g)).flatten()
                                    for g in range(8)])
        self._inverse = torch.argsort(self._gather, dim=1)

    def _element(self, g: int) -> tuple[int, bool]:
        k, flip = g % 4, g >= 4
        if not self._square:
            k = 2 * (k % 2)  # 0 or a half turn: a quarter turn would change the shape
        return k, flip

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        """Transforms ``td`` (batched, ``[B]``) out of place and returns the new tensordict."""
        if td.batch_dims != 1:
            raise ValueError(f"RandomD4 takes a batch of transitions [B], got batch_size "
                             f"{td.batch_size}.")
        draw = torch.randint(0, 8, (td.shape[0],), generator=self.generator)
        out = td.clone(False)
        keys = set(td.keys(True, True))
        for key in PIXEL_KEYS + MASK_KEYS:
            if key in keys:
                out.set(key, self._apply(td.get(key), draw, is_mask=key in MASK_KEYS))
        if "action" in keys:
            action = td.get("action")
            inverse = self._inverse.to(action.device)[draw.to(action.device)]
            out.set("action", inverse.gather(1, action.reshape(-1, 1)).view_as(action))
        return out

    def _apply(self, x: torch.Tensor, draw: torch.Tensor, *, is_mask: bool) -> torch.Tensor:
        """One gather per tensor: every map of sample ``i`` under element ``draw[i]``."""
        shape = x.shape
        n = self.height * self.width
        if (is_mask and shape[1:] != (n,)) or (
                not is_mask and shape[-2:] != (self.height, self.width)):
            raise ValueError(f"RandomD4 built for {self.height}x{self.width} maps, got a tensor "
                             f"of shape {tuple(shape)}.")
        flat = x.reshape(shape[0], -1, n)
        index = self._gather.to(x.device)[draw.to(x.device)].unsqueeze(1).expand_as(flat)
        return flat.gather(2, index).reshape(shape)
