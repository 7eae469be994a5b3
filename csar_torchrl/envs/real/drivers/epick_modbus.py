"""Robotiq EPick over Modbus RTU: the register codec and :class:`EPickModbusGripper`.

Robotiq's register map: robot-output (commands) at 0x03E8 written with FC16, robot-input
(status) at 0x07D0 read with FC04, unit id 9, 115200 8N1; the byte layout of each register is
PickNik's ``ros2_epick_gripper``. Variable names are the URCap's
(:mod:`~csar_torchrl.envs.real.drivers.epick`).
"""

from __future__ import annotations

from csar_torchrl.envs.real.drivers._optional import require
from csar_torchrl.envs.real.drivers.epick import EPickLogic
from csar_torchrl.envs.real.interfaces import GripperError

__all__ = ["EPickModbusGripper", "MODBUS_INPUT_ADDRESS", "MODBUS_OUTPUT_ADDRESS",
           "decode_input_registers", "encode_output_registers"]

#: Robotiq register map: robot-output (commands) from 0x03E8, robot-input (status) from 0x07D0.
MODBUS_OUTPUT_ADDRESS = 0x03E8
MODBUS_INPUT_ADDRESS = 0x07D0


def encode_output_registers(state: dict) -> list[int]:
    """Pack the command bytes into three 16-bit registers (big-endian byte pairs).

    Byte 0 = ACT | MOD<<1 | GTO<<3 | ATR<<4, bytes 1-2 reserved, byte 3 = POS (requested
    vacuum), byte 4 = SPE (timeout), byte 5 = FOR (minimum vacuum).

    Examples:
        >>> encode_output_registers({"ACT": 1, "MOD": 1, "GTO": 1, "POS": 0, "SPE": 20,
        ...                          "FOR": 75})
        [2816, 0, 5195]
    """
    b0 = (int(state.get("ACT", 0)) & 1) | ((int(state.get("MOD", 0)) & 3) << 1)
    b0 |= (int(state.get("GTO", 0)) & 1) << 3
    b0 |= (int(state.get("ATR", 0)) & 1) << 4
    bytes_ = [b0, 0, 0, int(state.get("POS", 0)) & 0xFF, int(state.get("SPE", 0)) & 0xFF,
              int(state.get("FOR", 0)) & 0xFF]
    return [(bytes_[i] << 8) | bytes_[i + 1] for i in (0, 2, 4)]


def decode_input_registers(registers) -> dict:
    """Unpack the three status registers (URCap names; ``POS`` = actual pressure).

    Byte 0 = ACT | MOD<<1 | GTO<<3 | STA<<4 | OBJ<<6, byte 1 = VAS, byte 2 = FLT (low nibble),
    byte 3 = PRE (request echo), byte 4 = POS (actual pressure), byte 5 reserved.

    Examples:
        >>> decode_input_registers([(0b10111011 << 8) | 0, 0, 0])["OBJ"]
        2
    """
    b = []
    for r in registers:
        b += [(int(r) >> 8) & 0xFF, int(r) & 0xFF]
    return {
        "ACT": b[0] & 1, "MOD": (b[0] >> 1) & 3, "GTO": (b[0] >> 3) & 1,
        "STA": (b[0] >> 4) & 3, "OBJ": (b[0] >> 6) & 3, "VAS": b[1] & 3, "FLT": b[2] & 0x0F,
        "PRE": b[3], "POS": b[4],
    }


class EPickModbusGripper(EPickLogic):
    """Robotiq EPick over Modbus RTU (USB/RS-485 adapter) via ``pymodbus``
    (``pip install csar_torchrl[epick]``, which brings ``pymodbus[serial]``, i.e. pyserial).

    Every transport failure is a :class:`GripperError`: pymodbus 3.16 raises
    ``ModbusIOException`` when the gripper does not answer (3.5 returned an error response);
    both, and serial-port ``OSError`` s, are reported with what to check.

    Args:
        port: serial device, e.g. ``"/dev/ttyUSB0"``.

    Keyword Args:
        slave_id: the gripper's Modbus unit id (Robotiq default 9).
        baudrate: 115200 (Robotiq default; 8N1).
        timeout: seconds pymodbus waits for each answer.
        retries: pymodbus retries per request.
        client: an already-built client with ``read_input_registers``/``write_registers``
            (pymodbus's API); by default ``pymodbus.client.ModbusSerialClient`` is created.
        grip_pressure, min_vacuum, release_pressure, poll_interval, clock, sleep: as
            :class:`~csar_torchrl.envs.real.epick.EPickLogic`.
    """

    def __init__(
        self,
        port: str = "/dev/ttyUSB0",
        *,
        slave_id: int = 9,
        baudrate: int = 115200,
        timeout: float = 1.0,
        retries: int = 1,
        client=None,
        **logic_kwargs,
    ):
        super().__init__(**logic_kwargs)
        self.slave_id = int(slave_id)
        self.port = port
        if client is None:
            pm = require("pymodbus.client")
            try:
                client = pm.ModbusSerialClient(
                    port=port, baudrate=baudrate, bytesize=8, parity="N", stopbits=1,
                    timeout=timeout, retries=retries,
                )
                connected = client.connect()
            except Exception as err:  # noqa: BLE001 - pymodbus/pyserial raise various types
                raise GripperError(
                    f"cannot open the EPick Modbus RTU port {port} ({type(err).__name__}: {err}); "
                    "install pymodbus with its serial extra (`pip install csar_torchrl[epick]`) "
                    "and check the USB/RS-485 adapter."
                ) from err
            if not connected:
                raise GripperError(
                    f"cannot open the EPick Modbus RTU port {port} at {baudrate} baud; check the "
                    "USB/RS-485 adapter, permissions (dialout group) and the gripper's power."
                )
        self.client = client
        self._command = {"ACT": 0, "MOD": 0, "GTO": 0, "ATR": 0, "POS": 0, "SPE": 0, "FOR": 0}
        self._unit_kw = self._detect_unit_kwarg(client)

    @staticmethod
    def _detect_unit_kwarg(client) -> str:
        """pymodbus renamed ``slave=`` to ``device_id=`` (3.10); use whichever exists."""
        import inspect

        try:
            params = inspect.signature(client.write_registers).parameters
        except (TypeError, ValueError):
            return "slave"
        for name in ("device_id", "slave", "unit"):
            if name in params:
                return name
        return "slave"

    def _call(self, what: str, fn, *args, **kwargs):
        """Run one pymodbus request; every failure (exception or error response) is a
        :class:`GripperError` naming the port, the unit and what to check."""
        hint = (f"check the gripper's power, the RS-485 wiring and that its unit id is "
                f"{self.slave_id} at 115200 8N1 on {self.port}")
        try:
            response = fn(*args, **{self._unit_kw: self.slave_id}, **kwargs)
        except (OSError, ValueError) as err:
            raise GripperError(f"EPick Modbus {what} failed ({err}); {hint}.") from err
        except Exception as err:  # pymodbus.exceptions.ModbusException (ModbusIOException...)
            if not type(err).__module__.startswith("pymodbus"):
                raise
            raise GripperError(
                f"EPick Modbus {what} failed ({type(err).__name__}: {err}); {hint}."
            ) from err
        if response is None or (hasattr(response, "isError") and response.isError()):
            raise GripperError(f"EPick Modbus {what} failed: {response!r}; {hint}.")
        return response

    def set_vars(self, **values: int) -> None:
        """Update the command bytes and write all three output registers (FC16)."""
        unknown = set(values) - set(self._command)
        if unknown:
            raise ValueError(f"unknown EPick command variable(s) {sorted(unknown)}; one of "
                             f"{sorted(self._command)}.")
        self._command.update({k: int(v) for k, v in values.items()})
        regs = encode_output_registers(self._command)
        self._call("write_registers", self.client.write_registers, MODBUS_OUTPUT_ADDRESS, regs)

    def get_var(self, name: str) -> int:
        """Read the three status registers (FC04) and return one field."""
        rr = self._call("read_input_registers", self.client.read_input_registers,
                        MODBUS_INPUT_ADDRESS, count=3)
        status = decode_input_registers(rr.registers)
        if name not in status:
            raise ValueError(f"unknown EPick status field {name!r}; one of {sorted(status)}.")
        return status[name]

    def close(self) -> None:
        """Close the serial port."""
        close = getattr(self.client, "close", None)
        if close is not None:
            close()
