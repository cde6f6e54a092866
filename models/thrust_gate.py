"""Which ticks the model describes: the vehicle under thrust, judged from telemetry alone.

On the ground (disarmed; armed with the motors at spin-arm, below spin-min; landed at ground idle) the
collective thrust u_z is near 0 and ground contact, not the model, holds the vehicle; in the first
seconds of a spool-up the vehicle still stands while its attitude controller pushes against the ground.
A tick is modelled when u_z is above a share of the motors' full thrust (the profile's airborne_thrust;
THRUST_ON_FRACTION is what `quadfdi profile` proposes for ArduPilot) and, if it was below that earlier,
came back above it at least SETTLE_S ago; a stream that starts under thrust starts in the air; a share of
0 models every tick. Identification fits only modelled ticks; detection skips the same ones (one rule,
this class).
"""

from __future__ import annotations

import math

from quadfdi.core.profile import VehicleProfile

THRUST_ON_FRACTION = 0.025
SETTLE_S = 2.0


def full_thrust(profile: VehicleProfile) -> float:
    """All motors at full thrust, in the profile's input units (N, or one motor's full thrust)."""
    return len(profile.motors) * profile.thrust.max_n


class ThrustGate:
    """Tick by tick: `update(t, u_z)` says whether the tick at time t (s) with collective thrust u_z is modelled."""

    __slots__ = ("threshold", "came_on", "was_on")

    def __init__(self, full: float, fraction: float = THRUST_ON_FRACTION) -> None:
        self.threshold = fraction * full if fraction > 0 else -math.inf
        self.came_on = -math.inf  # when the thrust last came on after being off
        self.was_on: bool | None = None  # None before the first tick with an input

    def update(self, t: float, u_z: float) -> bool:
        """Whether the tick is modelled; a tick without the input (NaN) is not, and changes nothing."""
        if u_z != u_z:
            return False
        on = bool(u_z > self.threshold)  # (always, with no threshold: came_on stays -inf)
        if on and self.was_on is False:
            self.came_on = t
        self.was_on = on
        return on and t - self.came_on >= SETTLE_S
