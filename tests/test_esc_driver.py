"""The ESC/servo driver against mock DroneCAN nodes on a python-can virtual bus."""

from __future__ import annotations

import asyncio
import errno
import itertools
import logging
import os
import threading
import time

import can
import pytest

from facadebot.drivers.base import Health
from facadebot.drivers.esc import LOOP_STALE_S, EscDriver
from facadebot.drivers.mock.dronecan_nodes import MockNode, run_nodes
from facadebot.errors import InputError
from facadebot.messages import EscStatus

_channels = itertools.count()


def run(body, *, node_timeout_s: float = 3.0, **driver_kw: object) -> None:
    channel = f"facadebot-test-{next(_channels)}"

    async def main() -> None:
        node_bus = can.Bus(interface="virtual", channel=channel)
        esc, servo = MockNode(node_bus, 20), MockNode(node_bus, 21)
        driver = EscDriver(
            interface="virtual",
            channel=channel,
            node_id=100,
            node_timeout_s=node_timeout_s,
            **driver_kw,  # type: ignore[arg-type]
        )
        started = asyncio.Event()
        try:
            async with asyncio.TaskGroup() as tg:
                nodes = tg.create_task(run_nodes(node_bus, esc, servo))
                drv = tg.create_task(driver.run(started))
                async with asyncio.timeout(5.0):
                    await started.wait()
                try:
                    await body(driver, drv, nodes, esc, servo)
                finally:
                    drv.cancel()
                    nodes.cancel()
        finally:
            node_bus.shutdown()

    asyncio.run(main())


def test_commands_stream_and_reach_the_nodes() -> None:
    async def body(driver, drv, nodes, esc, servo) -> None:
        driver.set(0.3, -0.5)
        async with asyncio.timeout(5.0):
            while not (
                esc.history
                and esc.history[-1] == pytest.approx(0.3, abs=1e-3)
                and esc.commands > 10
            ):
                esc.got_command.clear()
                await esc.got_command.wait()
        assert servo.output == pytest.approx(-0.5, abs=1e-6)
        async with asyncio.timeout(5.0):
            status = await driver.queue.get()
        assert isinstance(status, EscStatus)
        assert status.node_id == 20
        assert set(driver.nodes) >= {20}

    run(body)


def test_neutral_is_sent_explicitly_and_on_exit() -> None:
    async def body(driver, drv, nodes, esc, servo) -> None:
        driver.set(0.5, 0.2)
        async with asyncio.timeout(5.0):
            while esc.output != pytest.approx(0.5, abs=1e-3):
                esc.got_command.clear()
                await esc.got_command.wait()
        driver.neutral()
        async with asyncio.timeout(5.0):
            for node in (esc, servo):  # the servo's frame follows the ESC's on the bus
                while node.output != 0.0:
                    node.got_command.clear()
                    await node.got_command.wait()
        assert esc.history[-1] == 0.0
        assert servo.history[-1] == 0.0

    run(body)


def test_a_silent_driver_lets_the_esc_time_out() -> None:
    async def body(driver, drv, nodes, esc, servo) -> None:
        driver.set(0.4, 0.0)
        async with asyncio.timeout(5.0):
            while esc.output != pytest.approx(0.4, abs=1e-3):
                esc.got_command.clear()
                await esc.got_command.wait()
        driver.close()  # the process stalls: no more frames, and no goodbye
        async with asyncio.timeout(5.0):
            await esc.timed_out.wait()
        assert esc.output == 0.0

    run(body)


def test_the_stream_keeps_its_period_through_a_busy_loop_and_pauses_in_a_stall() -> None:
    """The 50 Hz stream runs on its own thread: a loop busy for less than LOOP_STALE_S does
    not hold it up; a longer stall silences it (the ESC's own timeout stops the truck)."""

    async def body(driver, drv, nodes, esc, servo) -> None:
        driver.set(0.3, 0.0)
        await commands_reach(esc, 0.3)
        t0 = time.monotonic()
        time.sleep(0.5)  # noqa: ASYNC251 - the event loop stalls: this is the fault
        t1 = time.monotonic()
        periods = [t for t in list(driver.command_times) if t0 <= t <= t1]
        assert periods, "the stream stopped at once: it waits for the loop"
        assert max(periods) <= t0 + LOOP_STALE_S + 0.03  # silent after LOOP_STALE_S
        assert driver.stream_paused > 0
        await commands_reach(esc, 0.3)  # the loop runs again: so does the stream

    run(body)


def test_the_stream_thread_runs_sched_fifo_or_says_why_not(caplog) -> None:  # type: ignore[no-untyped-def]
    policy: list[int] = []

    async def body(driver, drv, nodes, esc, servo) -> None:
        await commands_reach(esc, 0.0)
        (thread,) = [t for t in threading.enumerate() if t.name == "esc-stream"]
        assert thread.native_id is not None
        policy.append(os.sched_getscheduler(thread.native_id))
        assert os.sched_getparam(thread.native_id).sched_priority == (
            7 if policy[0] == os.SCHED_FIFO else 0
        )

    with caplog.at_level(logging.WARNING, logger="facadebot.drivers.esc"):
        run(body, stream_priority=7)
    refused = [r for r in caplog.records if "SCHED_FIFO 7 refused" in r.getMessage()]
    if policy[0] == os.SCHED_FIFO:  # allowed here (root, CAP_SYS_NICE or RLIMIT_RTPRIO ≥ 7)
        assert not refused
    else:  # refused: said once, with what to do
        assert policy[0] == os.SCHED_OTHER
        assert len(refused) == 1
        assert "LimitRTPRIO=7" in refused[0].getMessage()


def test_a_refused_real_time_priority_is_said_once_and_the_stream_goes_on(
    caplog, monkeypatch
) -> None:  # type: ignore[no-untyped-def]
    def refuse(*_a: object) -> None:
        raise PermissionError(errno.EPERM, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)

    async def body(driver, drv, nodes, esc, servo) -> None:
        driver.set(0.2, 0.0)
        await commands_reach(esc, 0.2)

    with caplog.at_level(logging.WARNING, logger="facadebot.drivers.esc"):
        run(body, stream_priority=7)
    (said,) = [r.getMessage() for r in caplog.records if "refused" in r.getMessage()]
    assert "SCHED_FIFO 7 refused (Operation not permitted)" in said
    assert "LimitRTPRIO=7" in said


async def _opened(channel: str) -> EscDriver:
    driver = EscDriver(interface="virtual", channel=channel)
    await driver.open()
    return driver


def test_keep_neutral_sends_only_when_the_bus_was_not_already_told_neutral() -> None:
    async def body() -> None:
        driver = await _opened(f"facadebot-test-{next(_channels)}")
        try:
            driver.neutral()
            assert driver.sent_frames == 2
            assert driver.last_sent == (0.0, 0.0)
            for _ in range(5):
                driver.keep_neutral()  # the stream repeats neutral: nothing extra now
            assert driver.sent_frames == 2
            driver.set(0.2, 0.1)
            driver.send_now()
            driver.keep_neutral()  # the bus was last told 0.2: neutral goes out at once
            assert driver.sent_frames == 6
            assert driver.last_sent == (0.0, 0.0)
        finally:
            driver.close()

    asyncio.run(body())


def test_a_silent_node_is_lost() -> None:
    async def body(driver, drv, nodes, esc, servo) -> None:
        async with asyncio.timeout(5.0):
            await driver.queue.get()  # telemetry: the ESC node is up (its NodeStatus came first)
        assert 20 in driver.nodes
        nodes.cancel()  # the ESC and servo fall off the bus
        async with asyncio.timeout(5.0):
            await driver.wait_for_health(Health.LOST)
        assert "silent" in driver.health_reason

    run(body, node_timeout_s=0.4)


def test_one_silent_node_of_two_keeps_the_driver_lost_without_flapping() -> None:
    """The servo falls off the bus while the ESC keeps talking: lost, naming the servo, and
    lost it stays (no ok in between, however many frames the ESC sends) until the servo is
    back. A health listener — the daemon's failsafe hook — commands neutral at the change."""
    lost_at: list[int] = []

    def failsafe(d: EscDriver) -> None:
        if d.health == Health.LOST:
            lost_at.append(len(d.health_changes))
            d.neutral()

    async def body(driver, drv, nodes, esc, servo) -> None:
        async with asyncio.timeout(5.0):
            await driver.wait_for_health(Health.OK)
            while not {20, 21} <= set(driver.nodes):
                await driver.queue.get()
        driver.add_health_listener(failsafe)
        driver.set(0.3, 0.1)
        await commands_reach(esc, 0.3)
        servo.silent = True
        async with asyncio.timeout(5.0):
            await driver.wait_for_health(Health.LOST)
        assert driver.health_reason.startswith("node 21 silent for "), driver.health_reason
        assert "(timeout 1.5 s)" in driver.health_reason
        await commands_reach(esc, 0.0)  # the listener's neutral reached the ESC node
        changes = len(driver.health_changes)
        telemetry = 0
        async with asyncio.timeout(5.0):
            while telemetry < 25:  # > 2 s of the ESC's 10 Hz esc.Status, and its NodeStatus
                telemetry += isinstance(await driver.queue.get(), EscStatus)
        assert driver.health == Health.LOST
        assert len(driver.health_changes) == changes  # no flapping to ok and back
        assert lost_at == [changes]
        servo.silent = False
        async with asyncio.timeout(5.0):
            await driver.wait_for_health(Health.OK)
        assert driver.throttle == 0.0  # neutral holds until someone commands again

    run(body, node_timeout_s=1.5)  # NodeStatus comes at 1 Hz


def failing_sends(bus: can.BusABC, failures: int | None) -> list[int]:
    """Make ``bus.send`` raise ENOBUFS (what a full socketcan queue gives) ``failures`` times,
    or always; returns a list that counts the failed sends."""
    real, failed = bus.send, [0]

    def send(msg: can.Message, timeout: float | None = None) -> None:
        if failures is None or failed[0] < failures:
            failed[0] += 1
            raise can.CanOperationError("Failed to transmit: No buffer space available", 105)
        real(msg, timeout)

    bus.send = send  # type: ignore[method-assign]
    return failed


async def commands_reach(esc: MockNode, value: float, n: int = 5) -> None:
    seen = 0
    async with asyncio.timeout(5.0):
        while seen < n:
            esc.got_command.clear()
            await esc.got_command.wait()
            seen += esc.output == pytest.approx(value, abs=1e-3)


def test_transient_send_errors_are_ridden_out() -> None:
    async def body(driver, drv, nodes, esc, servo) -> None:
        driver.set(0.25, 0.0)
        await commands_reach(esc, 0.25)
        failed = failing_sends(driver._bus, 10)  # 10 periods of ENOBUFS, then the queue drains
        await commands_reach(esc, 0.25)
        assert failed[0] == 10
        assert driver.send_failures == 0
        assert driver.stats.reconnects == 0
        assert driver.health == Health.OK

    run(body)


def test_persistent_send_errors_lose_the_bus_and_reopen_it() -> None:
    async def body(driver, drv, nodes, esc, servo) -> None:
        driver.set(0.25, 0.0)
        await commands_reach(esc, 0.25)
        failing_sends(driver._bus, None)  # this bus never sends again
        async with asyncio.timeout(5.0):
            await driver.wait_for_health(Health.LOST)
        assert "CAN send failing" in driver.health_reason
        await commands_reach(esc, 0.25)  # a new bus: the stream is back
        assert driver.stats.reconnects >= 1
        async with asyncio.timeout(5.0):
            await driver.wait_for_health(Health.OK)

    run(body)


def test_bad_settings_are_refused() -> None:
    driver = EscDriver(interface="virtual", channel="unused")
    with pytest.raises(InputError, match="throttle must be within"):
        driver.set(1.5, 0.0)


def test_the_same_driver_over_an_slcan_adapter_on_a_pty(tmp_path) -> None:
    """interface = "slcan": python-can's SLCAN bus talks LAWICEL over a real pty to a mock
    USB–CAN adapter, which bridges to the bus the mock ESC and servo are on."""
    from facadebot.drivers.mock.pty_device import PtyDevice
    from facadebot.drivers.mock.slcan_adapter import MockSlcanAdapter

    channel = f"facadebot-test-{next(_channels)}"
    device = PtyDevice(tmp_path / "slcan0")

    async def main() -> None:
        node_bus = can.Bus(interface="virtual", channel=channel)
        adapter_bus = can.Bus(interface="virtual", channel=channel)
        esc, servo = MockNode(node_bus, 20), MockNode(node_bus, 21)
        adapter = MockSlcanAdapter(device, adapter_bus)
        driver = EscDriver(
            interface="slcan", channel=str(device.path), bitrate=500_000, slcan_open_delay_s=0.0
        )
        started = asyncio.Event()
        try:
            async with asyncio.TaskGroup() as tg:
                tasks = [
                    tg.create_task(run_nodes(node_bus, esc, servo)),
                    tg.create_task(adapter.run()),
                    tg.create_task(driver.run(started)),
                ]
                async with asyncio.timeout(5.0):
                    await started.wait()
                driver.set(0.3, 0.4)
                await commands_reach(esc, 0.3)
                assert servo.output == pytest.approx(0.4, abs=1e-3)  # float16 on the wire
                async with asyncio.timeout(5.0):
                    status = await driver.queue.get()  # telemetry came back through the adapter
                assert isinstance(status, EscStatus)
                assert adapter.bitrate == 500_000
                assert adapter.commands.index(b"S6") < adapter.commands.index(b"O")
                for t in tasks:
                    t.cancel()
        finally:
            node_bus.shutdown()
            adapter_bus.shutdown()
            device.close()

    asyncio.run(main())
