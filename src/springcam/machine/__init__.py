"""Machine control: GRBL protocol (``grbl``), streaming (``stream``), ports (``port``), the
simulated controller (``urlhandler/protocol_grblsim``) and the time planner (``planner``).

Importing this package does not import pyserial. It makes ``grblsim://`` known to
``serial.serial_for_url`` as soon as pyserial is (or has been) imported, by adding
``springcam.machine.urlhandler`` to ``serial.protocol_handler_packages``;
``port.open_port`` does the same before opening anything.
"""

from __future__ import annotations

import sys

URLHANDLER_PACKAGE = "springcam.machine.urlhandler"


def register_url_handler(serial_module=None) -> None:
    """Add our URL handlers (``grblsim://``) to pyserial's search list (idempotent)."""
    if serial_module is None:
        import serial as serial_module
    packages = serial_module.protocol_handler_packages
    if URLHANDLER_PACKAGE not in packages:
        packages.append(URLHANDLER_PACKAGE)


class _RegisterWhenSerialIsImported:
    """One-shot import hook: once ``serial`` has been executed, register our handlers.

    Why: ``serial.serial_for_url("grblsim://")`` should work after ``import springcam.machine``
    without this package paying for the pyserial import itself (the time planner lives here
    and must stay light).
    """

    @classmethod
    def find_spec(cls, fullname, path=None, target=None):
        if fullname != "serial":
            return None
        if cls in sys.meta_path:
            sys.meta_path.remove(cls)
        from importlib.machinery import PathFinder

        spec = PathFinder.find_spec(fullname, path)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return None  # let the normal machinery find it; open_port registers later
        exec_module = spec.loader.exec_module

        def exec_then_register(module):
            exec_module(module)
            register_url_handler(module)

        spec.loader.exec_module = exec_then_register
        return spec


if "serial" in sys.modules:
    register_url_handler(sys.modules["serial"])
elif _RegisterWhenSerialIsImported not in sys.meta_path:
    sys.meta_path.insert(0, _RegisterWhenSerialIsImported)
