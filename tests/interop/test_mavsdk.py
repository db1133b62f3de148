"""MAVSDK (the `mavsdk` PyPI package, native binding >= 4) flies the built-in SITL as it
flies PX4: connect, see it healthy and armable, arm, take off, offboard, land."""
import asyncio

# A missing MAVSDK is a failure (tools/requirements-test.txt installs it), not a skip that
# lets "all tests passed" hide it.
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync


async def first(gen, cond, timeout):
    async def go():
        async for x in gen:
            if cond(x):
                return x
    return await asyncio.wait_for(go(), timeout)


async def fly_north(offboard, telemetry, mode):
    """Offboard at 1 m/s north until it has flown 1.5 m at that speed (MAVSDK requires a
    setpoint before start(), as PX4 does), in `mode` where the autopilot names one, then
    offboard stopped."""
    await offboard.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))
    await offboard.start()
    if mode is not None:
        await first(telemetry.subscribe_flight_mode(), lambda m: m == mode, 5)
    start = await first(telemetry.subscribe_position_velocity_ned(), lambda p: True, 5)
    # Waited for, generously, not timed: MAVSDK's samples carry no autopilot clock.
    last = start

    def flown(p):
        nonlocal last
        last = p
        return p.position.north_m - start.position.north_m > 1.5 and abs(p.velocity.north_m_s - 1.0) < 0.2

    try:
        await first(telemetry.subscribe_position_velocity_ned(), flown, 30)
    except asyncio.TimeoutError:
        moved = last.position.north_m - start.position.north_m
        raise AssertionError(f"flew north {moved} m at {last.velocity.north_m_s} m/s under offboard") from None
    await offboard.stop()


async def fly(port):
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=15.0)
        assert system is not None, "MAVSDK discovered the autopilot"
        telemetry = TelemetryAsync(system)
        action = ActionAsync(system)
        offboard = OffboardAsync(system)
        health = await first(telemetry.subscribe_health(), lambda h: h.is_armable and h.is_global_position_ok and h.is_home_position_ok, 20)
        assert health.is_local_position_ok
        await action.set_takeoff_altitude(4.0)
        await action.arm()
        await first(telemetry.subscribe_armed(), bool, 5)
        await action.takeoff()
        pos = await first(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 3.7, 30)
        assert pos.relative_altitude_m < 4.5
        await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 10)
        await fly_north(offboard, telemetry, FlightMode.OFFBOARD)
        await action.land()
        await first(telemetry.subscribe_landed_state(), lambda s: s == LandedState.ON_GROUND, 40)
        await first(telemetry.subscribe_armed(), lambda a: not a, 10)


def test_mavsdk_connects_arms_takes_off_flies_offboard_and_lands(sitl):
    port = sitl(drones=1, speed=2.0)
    asyncio.run(asyncio.wait_for(fly(port), 120))


async def fly_ardupilot(port):
    """MAVSDK's ArduPilot path: its flight modes map to ArduCopter's, take-off and offboard
    are GUIDED's."""
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"tcpout://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=15.0)
        assert system is not None, "MAVSDK discovered the autopilot"
        telemetry = TelemetryAsync(system)
        action = ActionAsync(system)
        await first(telemetry.subscribe_health(), lambda h: h.is_armable and h.is_global_position_ok, 20)
        await action.set_takeoff_altitude(4.0)
        await action.arm()
        await first(telemetry.subscribe_armed(), bool, 5)
        await action.takeoff()
        pos = await first(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 3.7, 30)
        assert pos.relative_altitude_m < 4.5
        # Offboard is GUIDED's velocity targets to MAVSDK on ArduPilot.
        await fly_north(OffboardAsync(system), telemetry, None)
        await action.land()
        await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.LAND, 10)
        await first(telemetry.subscribe_landed_state(), lambda s: s == LandedState.ON_GROUND, 40)
        await first(telemetry.subscribe_armed(), lambda a: not a, 20)


def test_mavsdk_flies_an_ardupilot_drone_arm_takeoff_offboard_land(sitl):
    port = sitl(drones=1, speed=2.0, flavour="ardupilot")
    asyncio.run(asyncio.wait_for(fly_ardupilot(port), 120))
