"""The sd_notify protocol (READY=1, WATCHDOG=1, STATUS=, STOPPING=1) over $NOTIFY_SOCKET, stdlib only.

systemd's Type=notify unit waits for READY=1 and, with WatchdogSec, restarts the service when WATCHDOG=1
stops arriving (a stuck loop). Outside systemd ($NOTIFY_SOCKET unset) every call is a no-op.
"""

from __future__ import annotations

import logging
import os
import socket

log = logging.getLogger(__name__)


class Notifier:
    """A datagram sender to the service manager's notification socket (path or abstract '@name')."""

    def __init__(self, address: str | None = None) -> None:
        address = os.environ.get("NOTIFY_SOCKET") if address is None else address
        self._sock: socket.socket | None = None
        self._address: str | bytes = ""
        if address:
            self._address = "\0" + address[1:] if address.startswith("@") else address
            # Non-blocking: a service manager that does not read must never stall the control loop.
            kind = socket.SOCK_DGRAM | socket.SOCK_CLOEXEC | socket.SOCK_NONBLOCK
            self._sock = socket.socket(socket.AF_UNIX, kind)
        self._last_status = ""
        self.dropped = 0

    @property
    def enabled(self) -> bool:
        """True when a service manager listens."""
        return self._sock is not None

    def notify(self, *assignments: str) -> bool:
        """Send one datagram of newline-separated assignments without ever blocking; False on failure."""
        if self._sock is None:
            return False
        try:
            self._sock.sendto("\n".join(assignments).encode(), self._address)
        except BlockingIOError:
            self.dropped += 1  # the manager's queue is full; the next one will do
            return False
        except OSError as exc:
            log.warning("sd_notify to %r failed: %s", self._address, exc)
            return False
        return True

    def ready(self, status: str) -> bool:
        """READY=1 with a status line."""
        self._last_status = status
        return self.notify("READY=1", f"STATUS={status}")

    def watchdog(self) -> bool:
        """WATCHDOG=1: the loop is alive."""
        return self.notify("WATCHDOG=1")

    def status(self, status: str) -> bool:
        """STATUS=<text>, sent only when it changes."""
        if status == self._last_status:
            return True
        self._last_status = status
        return self.notify(f"STATUS={status}")

    def stopping(self, status: str = "stopping") -> bool:
        """STOPPING=1 with a status line."""
        return self.notify("STOPPING=1", f"STATUS={status}")

    def close(self) -> None:
        """Release the socket."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def watchdog_interval_s(environ: dict[str, str] | None = None) -> float | None:
    """Half of $WATCHDOG_USEC in seconds (systemd's advice), or None when no watchdog is armed.

    $WATCHDOG_PID, when set, must be this process: otherwise the watchdog is meant for another.
    """
    env = os.environ if environ is None else environ
    usec = env.get("WATCHDOG_USEC", "")
    pid = env.get("WATCHDOG_PID", "")
    if not usec:
        return None
    if pid and pid != str(os.getpid()):
        return None
    try:
        value = int(usec)
    except ValueError:
        log.warning("ignoring WATCHDOG_USEC=%r: not an integer", usec)
        return None
    return value / 2e6 if value > 0 else None
