"""``SafetyGripper``: the gripper's commands checked, and never sent in a dry run."""

from __future__ import annotations

import logging

from csar_torchrl.envs.real.interfaces import GripperDriver
from csar_torchrl.envs.real.safety.checks import as_positive
from csar_torchrl.envs.real.safety.limits import SafetyLimits, UnsafeCommandError

__all__ = ["SafetyGripper"]

logger = logging.getLogger("csar_torchrl.envs.real.safety")


class SafetyGripper(GripperDriver):
    """A :class:`GripperDriver` whose commands are checked; in dry run it never touches the
    gripper.

    Timeouts must be real numbers in ``(0, limits.max_gripper_timeout]``; anything else raises
    :class:`UnsafeCommandError` and is not sent; the gripper receives the checked float, never
    the caller's object. In dry run ``activate``/``grip``/``release``
    are logged (:attr:`command_log`) and ``grip``/``object_detected`` return ``False``.

    Args:
        gripper: the raw gripper driver.

    Keyword Args:
        limits: supplies ``max_gripper_timeout`` (default :class:`SafetyLimits()`).
        dry_run: log instead of calling the gripper.

    Examples:
        >>> class Fake(GripperDriver):
        ...     calls = 0
        ...     def activate(self, *, timeout=5.0): Fake.calls += 1
        ...     def grip(self, *, timeout=2.0): Fake.calls += 1; return True
        ...     def release(self, *, timeout=2.0): Fake.calls += 1
        ...     def object_detected(self): return True
        >>> dry = SafetyGripper(Fake(), dry_run=True)
        >>> dry.activate(); dry.grip(), Fake.calls
        (False, 0)
        >>> SafetyGripper(Fake()).grip(timeout=1.0), Fake.calls
        (True, 1)
    """

    def __init__(self, gripper: GripperDriver, *, limits: SafetyLimits | None = None,
                 dry_run: bool = False):
        if isinstance(gripper, SafetyGripper):
            raise ValueError("SafetyGripper: the gripper is already wrapped; pass it once.")
        if not isinstance(gripper, GripperDriver):
            raise ValueError(
                f"SafetyGripper needs a GripperDriver, got {type(gripper).__name__}; implement "
                "csar_torchrl.envs.real.interfaces.GripperDriver."
            )
        self.__gripper = gripper
        self.__dry_run = bool(dry_run)
        self.__cap = (limits if limits is not None else SafetyLimits()).max_gripper_timeout
        self.command_log: list[tuple[str, float]] = []
        self.n_sent = 0
        self.n_refused = 0

    @property
    def dry_run(self) -> bool:
        """Whether commands are logged instead of sent (read-only)."""
        return self.__dry_run

    def _timeout(self, what: str, timeout) -> float:
        try:
            return as_positive(timeout, self.__cap, f"{what} timeout", "max_gripper_timeout")
        except UnsafeCommandError as err:
            self.n_refused += 1
            logger.warning("SafetyGripper refused a command: %s", err)
            raise

    def _send(self, what: str, timeout) -> float | None:
        """The checked timeout when the command should reach the gripper, else ``None``.

        The timeout is converted to a float once and that checked float is what the gripper
        gets: an object whose ``__float__`` answers differently the next time cannot send an
        unchecked value.
        """
        t = self._timeout(what, timeout)
        if self.dry_run:
            self.command_log.append((what, t))
            logger.info("[dry run] gripper %s timeout=%.3f", what, t)
            return None
        self.n_sent += 1
        return t

    def activate(self, *, timeout: float = 5.0) -> None:
        """Checked ``activate`` (not called in dry run)."""
        t = self._send("activate", timeout)
        if t is not None:
            self.__gripper.activate(timeout=t)

    def grip(self, *, timeout: float = 2.0) -> bool:
        """Checked ``grip``; ``False`` in dry run."""
        t = self._send("grip", timeout)
        return False if t is None else bool(self.__gripper.grip(timeout=t))

    def release(self, *, timeout: float = 2.0) -> None:
        """Checked ``release`` (not called in dry run)."""
        t = self._send("release", timeout)
        if t is not None:
            self.__gripper.release(timeout=t)

    def object_detected(self) -> bool:
        """The gripper's object detection; ``False`` in dry run."""
        return False if self.dry_run else bool(self.__gripper.object_detected())

    def close(self) -> None:
        """Close the wrapped driver."""
        self.__gripper.close()

