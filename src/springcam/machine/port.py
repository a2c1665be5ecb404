"""Open a serial port by device name (``/dev/ttyUSB0``, ``COM3``) or pyserial URL
(``grblsim://?speed=100``, ``loop://``, ``spy://…``, ``socket://host:port``, ``rfc2217://…``).

The streamer only needs ``read``, ``write`` and ``in_waiting`` (see ``stream.Port``); this
module is the one place that knows about pyserial.
"""

from __future__ import annotations

import logging

from springcam.errors import InputError, MachineError
from springcam.machine import register_url_handler

log = logging.getLogger(__name__)

#: read timeout of opened ports: the reader thread wakes this often to check for a stop
READ_TIMEOUT_S = 0.05


def open_port(name: str, *, baud: int = 115200, timeout: float = READ_TIMEOUT_S):
    """Open ``name`` (device or URL) at ``baud``; return the pyserial port object.

    Raises ``InputError`` for a malformed URL or option, ``MachineError`` when the port
    cannot be opened (missing device, busy, no permission).
    """
    import serial

    register_url_handler(serial)
    if not name or not str(name).strip():
        raise InputError("no port given; pass --port /dev/ttyUSB0 (COM3 on Windows) or grblsim://")
    try:
        port = serial.serial_for_url(str(name), baudrate=int(baud), timeout=timeout,
                                     write_timeout=5.0)  # fmt: skip
    except ValueError as exc:
        raise InputError(f"port {name}: {exc}") from None
    except serial.SerialException as exc:
        hint = "check the cable and the name (ls /dev/ttyUSB* /dev/ttyACM*), close other senders"
        if "://" in str(name):
            hint = "check the URL; known schemes: grblsim, loop, spy, socket, rfc2217, hwgrep"
        raise MachineError(f"cannot open port {name}: {exc}; {hint}") from None
    log.info("opened %s at %d baud", name, baud)
    return port


def available_ports() -> list[str]:
    """Device names of the serial ports found on this computer."""
    from serial.tools import list_ports

    return sorted(p.device for p in list_ports.comports())
