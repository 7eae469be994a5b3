"""The bin beside the workspace: where picked objects are put down, and which places are taken.

A bin slot is an ``(x, y)`` put-down place outside the workspace. :class:`BinSlots` keeps, per
slot, whether an object lies there and the height it was put down at; the object count of a
robot cell (which has no ground truth) is the number of objects minus those in the bin.
:func:`cube_bin_slots` is the default layout for cubes: rows beside the workspace's ``-y`` edge.
"""

from __future__ import annotations

from collections.abc import Sequence

from csar_torchrl.envs.heightmap import Workspace
from csar_torchrl.envs.real.interfaces import RobotFaultError

__all__ = ["BinSlots", "cube_bin_slots"]

#: cube slots: the first slot's x from the workspace's low-x edge (metres)
CUBE_BIN_X_INSET = 0.05
#: cube slots: the first row's y below the workspace's low-y edge (metres): a 6.5 cm cube put
#: down there keeps about 4 cm off the workspace, and the row stays within the UR5's reach
CUBE_BIN_Y_OFFSET = 0.07
#: cube slots: free gap between two neighbouring cubes (metres)
CUBE_BIN_GAP = 0.02
#: cube slots per row
CUBE_BIN_ROW = 5


def cube_bin_slots(workspace: Workspace, n: int, cube_size: float) -> list[tuple[float, float]]:
    """``n`` put-down places for cubes of side ``cube_size``: rows of :data:`CUBE_BIN_ROW` on the
    workspace's ``-y`` side, :data:`CUBE_BIN_GAP` apart.

    Examples:
        >>> ws = Workspace.centered((0.45, 0.0), size=0.448, resolution=0.007)
        >>> [tuple(round(v, 3) for v in s) for s in cube_bin_slots(ws, 2, 0.065)]
        [(0.276, -0.294), (0.361, -0.294)]
    """
    (x0, _), (y0, _), _ = workspace.bounds
    pitch = cube_size + CUBE_BIN_GAP
    return [(x0 + CUBE_BIN_X_INSET + pitch * (k % CUBE_BIN_ROW),
             y0 - CUBE_BIN_Y_OFFSET - pitch * (k // CUBE_BIN_ROW)) for k in range(int(n))]


class BinSlots:
    """Which bin slots hold an object, and at what height each was put down.

    Args:
        slots: the ``(x, y)`` places.

    Examples:
        >>> bins = BinSlots([(0.3, -0.3), (0.4, -0.3)])
        >>> k = bins.next_free(); bins.put(k, height=0.05); bins.occupied(), bins.count()
        ([0], 1)
        >>> bins.take(0); bins.count()
        0
    """

    def __init__(self, slots: Sequence[Sequence[float]]):
        self.slots = [tuple(map(float, s)) for s in slots]
        self._used = {k: False for k in range(len(self.slots))}
        self._height: dict[int, float] = {}

    def __len__(self) -> int:
        return len(self.slots)

    def __getitem__(self, k: int) -> tuple[float, float]:
        return self.slots[k]

    def count(self) -> int:
        """Objects in the bin."""
        return sum(self._used.values())

    def occupied(self) -> list[int]:
        """The slots holding an object, in slot order."""
        return [k for k, used in self._used.items() if used]

    def next_free(self) -> int:
        """The first empty slot; :class:`RobotFaultError` if the bin is full."""
        free = [k for k, used in self._used.items() if not used]
        if not free:
            raise RobotFaultError("all bin slots are full; empty the bin (or add bin_slots).")
        return free[0]

    def put(self, k: int, *, height: float) -> None:
        """An object of ``height`` was put down in slot ``k``."""
        self._used[k] = True
        self._height[k] = float(height)

    def take(self, k: int) -> None:
        """The object of slot ``k`` was taken out."""
        self._used[k] = False
        self._height.pop(k, None)

    def height(self, k: int, default: float) -> float:
        """The height slot ``k``'s object was put down at (``default`` if unknown)."""
        return self._height.get(k, default)

    def empty_all(self) -> None:
        """Every object is back in the workspace (an operator reset, a re-laid simulated cell)."""
        self._used = {k: False for k in self._used}
        self._height = {}
