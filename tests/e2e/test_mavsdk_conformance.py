"""Conformance with a MAVLink client nobody here wrote: MAVSDK (4.x, ``mavsdk.asyncio``).

MAVSDK listens on a UDP port; a fleet of four sends to it. MAVSDK must discover every aircraft
as an autopilot, stream each one's position, and upload then download a mission on one of them.
"""

from __future__ import annotations

import asyncio

import pytest

try:
    from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk, Vehicle
    from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
except Exception as exc:  # ImportError, or the native library failing to load
    pytest.skip(f"MAVSDK-Python 4.x (mavsdk.asyncio) is not importable: {exc}; "
                "install the test extra: pip install -e '.[test,peers]'", allow_module_level=True)

from groundstation.shell import course as course_mod
from groundstation.avoid import geo

from .conftest import free_udp_port, write_course

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(90)]

N_PLANES = 4


async def discover(mavsdk, n, timeout=20.0):
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout
    while loop.time() < end:
        systems = await mavsdk.get_systems()
        pilots = [s for s in systems if await s.has_autopilot() and await s.is_connected()]
        if len(pilots) >= n:
            return {await s.get_system_id(): s for s in pilots}
        await asyncio.sleep(0.2)
    raise AssertionError(f"MAVSDK discovered {len(pilots)} autopilots of {n}")


async def first_position(system, timeout=10.0):
    telemetry = TelemetryAsync(system)
    stream = telemetry.subscribe_position()
    try:
        return await asyncio.wait_for(stream.__anext__(), timeout)
    finally:
        await stream.aclose()


def test_mavsdk_discovers_streams_and_transfers_a_mission(tmp_path, start_fleet):
    course_path = write_course(tmp_path / "four.course", N_PLANES, 500.0, seed=7)
    course = course_mod.load(course_path)
    port = free_udp_port()

    async def scenario():
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            start_fleet(course_path, f"udpout:127.0.0.1:{port}")
            systems = await discover(mavsdk, N_PLANES)
            assert set(systems) == {pid + 1 for pid in course.plane_ids}
            for s in systems.values():
                assert await s.autopilot_type() == Autopilot.ARDUPILOT
                assert await s.vehicle_type() == Vehicle.FIXED_WING

            # positions from every aircraft, where the course says it started
            positions = await asyncio.gather(*(first_position(systems[s]) for s in sorted(systems)))
            for sysid, pos in zip(sorted(systems), positions):
                lat0, lon0, alt0 = course.routes[sysid - 1].start
                assert float(geo.distance(pos.latitude_deg, pos.longitude_deg, lat0, lon0)) < 500
                assert pos.relative_altitude_m == pytest.approx(alt0, abs=0.01)

            # mission upload and download on one of them
            mission = MissionRawAsync(systems[2])
            items = []
            for k in range(4):
                items.append(MissionItem(seq=k, frame=6, command=16, current=1 if k == 0 else 0, autocontinue=1,
                                         param1=0.0, param2=0.0, param3=0.0, param4=0.0,
                                         x=int((32.6 + 0.001 * k) * 1e7), y=int((-85.49 - 0.001 * k) * 1e7),
                                         z=100.0 + k, mission_type=0))
            await asyncio.wait_for(mission.upload_mission(items), 20)
            back = await asyncio.wait_for(mission.download_mission(), 20)
            key = lambda it: (it.seq, it.frame, it.command, it.x, it.y, round(it.z, 3), it.autocontinue)  # noqa: E731
            assert [key(i) for i in back] == [key(i) for i in items]

    asyncio.run(asyncio.wait_for(scenario(), 75))
