"""SocketCAN in the guest: python-can's socketcan interface on vcan0, and the kernel's echo."""

from __future__ import annotations

import can


def test_socketcan_bus_on_vcan0_receives_own_frames_when_asked(vcan0: str) -> None:
    with can.Bus(interface="socketcan", channel=vcan0, receive_own_messages=True) as bus:
        bus.send(can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False))
        echo = bus.recv(5.0)
    assert echo is not None and echo.arbitration_id == 0x123 and bytes(echo.data) == b"\x01\x02"
