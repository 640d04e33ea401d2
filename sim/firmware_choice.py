"""Which firmware core a simulator runs: the C library (sim/firmware_c.py) or the Python reference
(sim/firmware.py). Apart from both, so that neither core's module imports the other.
"""

from __future__ import annotations

import functools
import logging
import os

from sim.errors import SimConfigError
from sim.firmware import CoreConfig, Firmware, FirmwareParams, ReferenceCore
from sim.firmware_c import CCore, FirmwareLibraryError, library_path, load
from vtrack.vehicle import VehicleParams

log = logging.getLogger(__name__)

FIRMWARE_CHOICES = ("auto", "c", "python")
FIRMWARE_ENV = "VTRACK_FIRMWARE"  # what "auto" means in this process: c, python or auto (the default)


def open_firmware(choice: str, vehicle: VehicleParams, params: FirmwareParams) -> Firmware:
    """The firmware with the chosen core: "c", "python", or "auto" ($VTRACK_FIRMWARE, else the C core when
    its library is built and the Python reference otherwise, saying why in the log)."""
    config = CoreConfig.of(vehicle, params)
    if _resolve(os.environ.get(FIRMWARE_ENV, "auto") if choice == "auto" else choice) == "python":
        return Firmware(ReferenceCore(config), "python")
    return Firmware(CCore(config), "c")


@functools.cache
def _resolve(requested: str) -> str:
    """"c" or "python" for a request (logged once per process and request)."""
    if requested not in FIRMWARE_CHOICES:
        raise SimConfigError(f"firmware must be one of {', '.join(FIRMWARE_CHOICES)}, got {requested!r} "
                             f"(argument or ${FIRMWARE_ENV})")
    if requested == "python":
        log.info("firmware: the Python reference core (sim/firmware.py), as requested")
        return "python"
    try:
        load()
    except FirmwareLibraryError as exc:
        if requested == "c":
            raise SimConfigError(f"firmware c: {exc}") from None
        log.warning("firmware: the Python reference core (sim/firmware.py), because %s", exc)
        return "python"
    log.info("firmware: the C core %s", library_path())
    return "c"
