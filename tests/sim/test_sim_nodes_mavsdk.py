"""End to end through the bus-coupled sim: an unmodified MAVSDK client flies the SITL FCU node,
whose motors drive the PyBullet physics node (lockstep, paced to wall time), over UDP like
against PX4 SITL. Local position from the truth (``local_position_source = "truth"``)."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any, TypeVar

import pytest
from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync

from messages.sim import SimMode, SimTruth
from messages.topics import SIM_TRUTH
from sim.nodes.fcu import FcuNode, FcuNodeConfig
from sim.nodes.physics import PhysicsNode, PhysicsNodeConfig
from sim.worlds.spec import WorldSpec
from tests.sim.mavsdk_helpers import first, free_udp_port, until

T = TypeVar("T")








async def fly(port: int, z: Callable[[], float]) -> dict[str, Any]:
    seen: dict[str, Any] = {}
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=10.0)
        assert system is not None, "MAVSDK found no autopilot"
        seen["autopilot"] = await system.autopilot_type()
        action, offboard, telemetry = ActionAsync(system), OffboardAsync(system), \
            TelemetryAsync(system)
        await first(telemetry.subscribe_position_velocity_ned(), lambda _: True, 5.0)
        await asyncio.wait_for(action.arm(), 5.0)
        await first(telemetry.subscribe_armed(), bool, 3.0)
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, -1.0, 0.0))
        await asyncio.wait_for(offboard.start(), 5.0)
        await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 3.0)
        await until(lambda: z() > 1.2, 8.0, "climb to 1.2 m")
        seen["z_top"] = z()
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.8, 0.0))
        await first(telemetry.subscribe_landed_state(), lambda s: s == LandedState.ON_GROUND, 10.0)
        await asyncio.wait_for(offboard.stop(), 5.0)
        await asyncio.wait_for(action.disarm(), 5.0)
        await first(telemetry.subscribe_armed(), lambda a: not a, 3.0)
    return seen


@pytest.mark.timeout(60)
def test_unmodified_mavsdk_flies_the_bus_coupled_sim(bus, start_service,
                                                     typed_inbox) -> None:
    port = free_udp_port()
    truths = typed_inbox(bus, SIM_TRUTH.name, SimTruth)
    fcu = start_service(FcuNode, bus, name="fcu", config=FcuNodeConfig(
        local_position_source="truth", api_remote_port=port, api_bind_port=0, nuc_bind_port=0,
        nuc_remote_port=0))
    physics = start_service(PhysicsNode, bus, name="physics", config=PhysicsNodeConfig(
        world=WorldSpec(length_m=50.0), mode=SimMode.LOCKSTEP))

    def z() -> float:
        items = truths.items
        return items[-1].pos_w_m[2] if items else 0.0

    seen = asyncio.run(fly(port, z))
    assert seen["autopilot"] == Autopilot.PX4
    assert seen["z_top"] > 1.2
    assert not fcu.loop.core.armed
    assert fcu.shell is not None and fcu.shell.errors == 0
    assert physics.core.physics.collisions == 0
    last = truths.items[-1]
    assert last.in_contact and last.pos_w_m[2] < 0.2
