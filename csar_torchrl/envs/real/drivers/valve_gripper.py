"""``ToolDigitalOutputGripper``: a vacuum ejector or valve on a UR digital output (ur_rtde IO).

For grippers without a controller of their own: ``setToolDigitalOut`` / ``setStandardDigitalOut``
of ur_rtde's ``RTDEIOInterface`` switch the valve (they return ``False`` on failure, which
raises :class:`~csar_torchrl.envs.real.interfaces.GripperError`), and an optional vacuum switch
on a digital input, read through ``RTDEReceiveInterface.getDigitalInState``, detects the object.
"""

from __future__ import annotations

import time

from csar_torchrl.envs.real.drivers._optional import require
from csar_torchrl.envs.real.interfaces import GripperDriver, GripperError

__all__ = ["ToolDigitalOutputGripper"]

#: ``getDigitalInState`` bit of the tool connector's input 0 (bits 0-7 are the standard inputs,
#: 8-15 the configurable ones, 16-17 the tool's: RTDE ``actual_digital_input_bits``)
TOOL_INPUT_OFFSET = 16


class ToolDigitalOutputGripper(GripperDriver):
    """A vacuum ejector/valve switched by a UR tool (or standard) digital output.

    Object detection comes from a vacuum switch on a digital input, if wired; otherwise it is
    unknown and :meth:`grip` returns True (say so in your results: the reward then needs a
    vision check).

    Args:
        robot_ip: the controller's IP (ur_rtde's ``RTDEIOInterface`` and
            ``RTDEReceiveInterface`` are opened), unless ``io``/``receive`` are given.

    Keyword Args:
        output: digital output index driving the valve.
        tool_output: True for the tool connector's output, False for a standard output.
        sensor_input: digital input index of a vacuum switch (None if absent).
        sensor_tool_input: True if that input is on the tool connector.
        settle_time: seconds to wait after switching before reading the sensor.
        io, receive: pre-built ur_rtde interfaces (tests, or sharing a connection).

    Examples:
        >>> class IO:  # stands in for ur_rtde's RTDEIOInterface
        ...     def setToolDigitalOut(self, i, v): self.state = v; return True
        >>> valve = ToolDigitalOutputGripper(io=IO(), settle_time=0.0)
        >>> valve.grip(), valve.object_detected()  # no vacuum switch: the valve state
        (True, True)
        >>> valve.release(); valve.object_detected()
        False
    """

    def __init__(
        self,
        robot_ip: str | None = None,
        *,
        output: int = 0,
        tool_output: bool = True,
        sensor_input: int | None = None,
        sensor_tool_input: bool = True,
        settle_time: float = 0.3,
        io=None,
        receive=None,
    ):
        if io is None or (sensor_input is not None and receive is None):
            if robot_ip is None:
                raise ValueError("ToolDigitalOutputGripper needs robot_ip (or io= and receive=).")
            if io is None:
                io = require("rtde_io").RTDEIOInterface(robot_ip)
            if sensor_input is not None and receive is None:
                receive = require("rtde_receive").RTDEReceiveInterface(robot_ip)
        self.io, self.receive = io, receive
        self.output, self.tool_output = int(output), bool(tool_output)
        self.sensor_input, self.sensor_tool_input = sensor_input, bool(sensor_tool_input)
        self.settle_time = float(settle_time)
        self._on = False

    def _set(self, value: bool) -> None:
        fn = self.io.setToolDigitalOut if self.tool_output else self.io.setStandardDigitalOut
        ok = fn(self.output, bool(value))
        if ok is False:
            raise GripperError(
                f"ur_rtde refused to set {'tool' if self.tool_output else 'standard'} digital "
                f"output {self.output} to {value}; check the RTDE connection and that the output "
                "is not controlled by another program."
            )
        self._on = bool(value)

    def activate(self, *, timeout: float = 5.0) -> None:
        """Start with the valve closed."""
        self._set(False)

    def grip(self, *, timeout: float = 2.0) -> bool:
        """Open the valve; True if the vacuum switch closes (or no switch is wired)."""
        self._set(True)
        if self.sensor_input is None:
            time.sleep(min(self.settle_time, timeout))
            return True
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.object_detected():
                return True
            time.sleep(0.01)
        return False

    def release(self, *, timeout: float = 2.0) -> None:
        """Close the valve."""
        self._set(False)
        time.sleep(min(self.settle_time, timeout))

    def object_detected(self) -> bool:
        """The vacuum switch, or the valve state if no switch is wired."""
        if self.sensor_input is None:
            return self._on
        if self.sensor_tool_input:
            return bool(self.receive.getDigitalInState(TOOL_INPUT_OFFSET
                                                        + int(self.sensor_input)))
        return bool(self.receive.getDigitalInState(int(self.sensor_input)))
