"""Per-track drive: a speed-controlled geared motor as its firmware runs it (integrated in sim.physics).

The setpoint passes a rate limiter (the firmware's acceleration clamp) and a first-order lag
(`lag_tau`, the current loop and filter delays of a small drive), then a PI speed loop produces the
belt force, limited to `force_limit` (stall torque at the sprocket). The belt speed is a state: the
motor force minus the ground's shear reaction and drive friction accelerate the reflected drive mass
(rotor and gearbox inertia seen at the belt). When the ground cannot react the motor force, the belt
spins up faster than the vehicle: the drive loses traction, as a real one does.

Defaults: a 12 V geared DC motor with ~0.8 N m at a 20 mm sprocket (40 N), rotor inertia reflected
through the gearbox ~0.4 kg; the loaded speed loop (half the vehicle mass on each belt) settles in
~10 ms on top of the 30 ms lag, an overall response of ~40 ms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim.errors import SimConfigError
from vtrack.errors import require_positive


@dataclass(frozen=True, slots=True)
class DriveParams:
    """Parameters of one track's drive (both tracks are equal)."""

    lag_tau: float = 0.03  # s, first-order lag of the setpoint
    kp: float = 350.0  # N/(m/s), proportional gain of the speed loop
    ki: float = 7000.0  # N/m, integral gain of the speed loop
    force_limit: float = 40.0  # N, maximum belt force (torque limit at the sprocket)
    reflected_mass: float = 0.4  # kg, rotor and gearbox inertia reflected to the belt
    friction: float = 2.0  # N/(m/s), viscous drive friction (also when coasting)

    def __post_init__(self) -> None:
        require_positive("drive parameter", {name: getattr(self, name) for name in (
            "lag_tau", "kp", "force_limit", "reflected_mass")}, SimConfigError)
        for name in ("ki", "friction"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise SimConfigError(f"drive parameter {name} must be finite and >= 0, got {value!r}")
