"""Commands to the flight controller and what it reports back."""

from __future__ import annotations

from dataclasses import dataclass

from messages.codec import json_message
from messages.common import FlightMode, LandedState, Vec3


@json_message("adit.AttitudeRateThrust")
@dataclass(frozen=True)
class AttitudeRateThrust:
    """Body-rate + collective-thrust command (MAVLink SET_ATTITUDE_TARGET, type_mask bit 7).

    ``rates_b_radps``: body rates (FLU) [rad/s]; ``thrust_norm``: collective thrust, 0..1 of
    the maximum.
    """

    t_ns: int
    rates_b_radps: Vec3
    thrust_norm: float

    def __post_init__(self) -> None:
        if not 0.0 <= self.thrust_norm <= 1.0:
            raise ValueError(f"thrust_norm {self.thrust_norm} outside 0..1")


@json_message("adit.VehicleStatus")
@dataclass(frozen=True)
class VehicleStatus:
    """Flight-controller status: armed state, mode and landed state."""

    t_ns: int
    armed: bool
    mode: FlightMode
    landed: LandedState
