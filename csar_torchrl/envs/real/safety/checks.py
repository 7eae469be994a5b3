"""Validation of one command's numbers and of the arm's reads, as the safety layer does it.

Every function refuses what it cannot verify: a value passes only when each check is
positively true (``not (value <= limit)`` refuses NaN), and a refusal is an
:class:`~csar_torchrl.envs.real.safety.limits.UnsafeCommandError` naming the problem and the fix.
"""

from __future__ import annotations

import logging
import math
import numbers

import numpy as np

from csar_torchrl.envs.real.safety.limits import MAX_ROTVEC_NORM, UnsafeCommandError, scaled_norm
from csar_torchrl.envs.real.se3 import rotvec_to_matrix

__all__ = ["as_positive", "as_real", "as_vector", "describe", "finite6", "move_duration",
           "read_twice", "rotvec_matrix"]

logger = logging.getLogger("csar_torchrl.envs.real.safety")


def describe(value, limit: int = 120) -> str:
    """``repr(value)`` for an error message: shortened, and never raising.

    A command's value may be anything (a huge integer, an object whose ``__repr__`` raises);
    the refusal must still be an :class:`UnsafeCommandError` that names it.

    Examples:
        >>> describe(10**400)[:12], len(describe(10**400))
        ('100000000000', 120)
        >>> class Odd:
        ...     def __repr__(self): raise RuntimeError
        >>> describe(Odd())
        '<Odd object whose repr() raises>'
    """
    try:
        text = repr(value)
    except Exception:  # noqa: BLE001 - the message must not fail
        text = f"<{type(value).__name__} object whose repr() raises>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def as_vector(value, n: int, name: str) -> np.ndarray:
    """``value`` as ``n`` finite float64 numbers, read **once** (a new array: what is checked is
    what is sent, whatever ``__array__``/``__iter__`` answers later).

    Raises:
        UnsafeCommandError: ``value`` cannot be read as an array (e.g. a tensor that requires
            grad, an ``__array__`` that raises), is not real numbers (strings, ``None``,
            booleans, complex, objects, integers too large for float64), has the wrong shape, or
            holds NaN / inf.

    Examples:
        >>> as_vector([0.5, 0, 0.2, 3.14, 0, 0], 6, "pose").tolist()
        [0.5, 0.0, 0.2, 3.14, 0.0, 0.0]
        >>> try:
        ...     as_vector([0.5, 0, 0.2, 3.14, 0, None], 6, "pose")
        ... except UnsafeCommandError as err:
        ...     print(str(err).split(",")[0])
        pose must be 6 real numbers
    """
    try:
        raw = np.asarray(value)
        kind = raw.dtype.kind
    except Exception as err:  # noqa: BLE001 - whatever cannot be read is refused
        raise UnsafeCommandError(
            f"{name} must be {n} numbers, got {describe(value)}, which cannot be read as an "
            f"array ({describe(err)}); pass a list/array of {n} floats (a tensor: "
            "t.detach().cpu().numpy())."
        ) from err
    if kind not in "fiu":
        raise UnsafeCommandError(
            f"{name} must be {n} real numbers, got {describe(value)} (dtype {raw.dtype}); pass "
            f"a list/array of {n} floats."
        )
    if raw.shape != (n,):
        raise UnsafeCommandError(
            f"{name} must have shape ({n},), got {raw.shape}; pass exactly {n} floats."
        )
    with np.errstate(all="ignore"):  # a float128 beyond float64 becomes inf: refused below
        arr = raw.astype(np.float64)  # a copy, never a view of the caller's array
    if not np.all(np.isfinite(arr)):
        raise UnsafeCommandError(f"{name} contains NaN or inf: {arr.tolist()}; refusing to move.")
    return arr


def as_real(value, name: str) -> float:
    """``value`` as a float, converted **once** (the checked float is the one to send).

    Raises:
        UnsafeCommandError: ``value`` is not a real number (strings, booleans, complex, arrays,
            tensors, ``timedelta64``) or ``float(value)`` fails (an integer too large for
            float64, a ``__float__`` that raises).

    Examples:
        >>> as_real(1, "speed"), as_real(np.float32(0.5), "speed")
        (1.0, 0.5)
        >>> try:
        ...     as_real(10**400, "speed")
        ... except UnsafeCommandError as err:
        ...     print(str(err).split(":")[0])
        speed must be a real number
    """
    if isinstance(value, (bool, np.bool_, np.timedelta64)) or not isinstance(value, numbers.Real):
        raise UnsafeCommandError(
            f"{name} must be a real number, got {describe(value)} ({type(value).__name__})."
        )
    try:
        return float(value)  # exactly a float (Python converts a float subclass's answer)
    except Exception as err:  # noqa: BLE001 - OverflowError, a raising __float__, ...
        raise UnsafeCommandError(
            f"{name} must be a real number: float({describe(value)}) fails ({describe(err)})."
        ) from err


def as_positive(value, cap: float, name: str, limit_name: str) -> float:
    """``value`` as a float in ``(0, cap]``, converted once (see :func:`as_real`).

    Examples:
        >>> as_positive(0.2, 0.5, "speed", "max_linear_speed")
        0.2
    """
    v = as_real(value, name)
    if not (0.0 < v < math.inf):
        raise UnsafeCommandError(f"{name} must be a finite number > 0, got {describe(value)}.")
    if not v <= cap:
        raise UnsafeCommandError(
            f"{name} {v:.4g} exceeds the limit {limit_name}={cap:.4g}; command a slower move "
            f"or raise SafetyLimits.{limit_name} deliberately."
        )
    return v


def move_duration(distance: float, speed: float, acceleration: float) -> float:
    """Trapezoidal (or triangular) profile duration; NaN in gives NaN out (then refused)."""
    if distance == 0.0:
        return 0.0
    if distance <= speed * (speed / acceleration):  # never reaches cruise speed
        return 2.0 * math.sqrt(distance / acceleration)
    return distance / speed + speed / acceleration


def rotvec_matrix(rotvec: np.ndarray, what: str) -> np.ndarray:
    """Rotation matrix of a finite rotation vector, refusing ones longer than 2 pi."""
    if not float(np.max(np.abs(rotvec))) <= MAX_ROTVEC_NORM:
        raise UnsafeCommandError(
            f"{what} rotation vector {rotvec.tolist()} is longer than 2*pi; a UR rotation "
            "vector is axis*angle with angle <= pi (as getActualTCPPose reports): command the "
            "equivalent short rotation."
        )
    angle = scaled_norm(rotvec)
    if not angle <= MAX_ROTVEC_NORM:
        raise UnsafeCommandError(
            f"{what} rotation vector {rotvec.tolist()} has norm {angle:.4g} > 2*pi; command the "
            "equivalent short rotation."
        )
    return rotvec_to_matrix(rotvec)



def read_twice(read, validate):
    """``validate(read())``, once more if the first read fails or is invalid; else ``None``.

    A state that cannot be read (an exception, or ``validate`` returning ``None``) is unknown;
    the caller refuses to act on it.

    Examples:
        >>> read_twice(lambda: [0.0] * 6, finite6).tolist()
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        >>> read_twice(lambda: [float("nan")] * 6, finite6) is None
        True
    """
    for attempt in range(2):
        try:
            value = validate(read())
        except Exception as err:  # noqa: BLE001 - an unreadable value is unknown
            logger.warning("SafetyLayer: read %d of %s failed: %s", attempt + 1,
                           getattr(read, "__name__", "state"), err)
            continue
        if value is not None:
            return value
        logger.warning("SafetyLayer: read %d of %s returned an invalid value", attempt + 1,
                       getattr(read, "__name__", "state"))
    return None


def finite6(value) -> np.ndarray | None:
    """``value`` as 6 finite float64 numbers (a pose or joint vector), else ``None``."""
    arr = np.asarray(value, dtype=np.float64)
    return arr if arr.shape == (6,) and np.all(np.isfinite(arr)) else None
