"""The process's clock (facadebot.timebase): the standard library's at scale 1, and at another
scale a monotonic clock, sleeps, waits and an asyncio loop that all run that much faster.

Wall-clock bounds here are generous and one-sided where they can be: they check that scaled
waits are shortened by the scale, not how fast this machine is.
"""

from __future__ import annotations

import asyncio
import threading
import time

import pytest

from facadebot import timebase
from facadebot.cli import main
from facadebot.errors import InputError
from facadebot.timebase import ScaledEventLoop, Timebase, from_environ

from .onboard_harness import ROOT


class FakeTime:
    """``time.monotonic``/``monotonic_ns``/``time`` that tests set by hand."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, mono_s: float, utc_s: float) -> None:
        self.mono_s, self.utc_s = mono_s, utc_s
        monkeypatch.setattr(time, "monotonic", lambda: self.mono_s)
        monkeypatch.setattr(time, "monotonic_ns", lambda: round(self.mono_s * 1e9))
        monkeypatch.setattr(time, "time", lambda: self.utc_s)

    def advance(self, real_s: float) -> None:
        self.mono_s += real_s
        self.utc_s += real_s


def test_simulated_time_is_the_epoch_plus_real_time_since_times_the_scale(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    fake = FakeTime(monkeypatch, mono_s=1000.0, utc_s=1.7e9)
    clock = Timebase(3.0, epoch_ns=990_000_000_000)  # real 990 s
    assert clock.monotonic() == pytest.approx(990.0 + 10.0 * 3.0)
    assert clock.monotonic_ns() == 990_000_000_000 + 30_000_000_000
    # UTC: the wall's at the epoch, then 3× as fast.
    assert clock.utc() == pytest.approx(1.7e9 + 20.0)
    fake.advance(2.0)
    assert clock.monotonic() == pytest.approx(1026.0)
    assert clock.utc() == pytest.approx(1.7e9 + 2.0 + 24.0)


def test_at_scale_one_everything_is_the_standard_librarys(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    FakeTime(monkeypatch, mono_s=1234.5, utc_s=1.7e9)
    clock = Timebase(1.0, epoch_ns=0)
    assert clock.real
    assert clock.monotonic() == 1234.5
    assert clock.monotonic_ns() == 1_234_500_000_000
    assert clock.utc() == 1.7e9
    loop = clock.new_event_loop()
    try:
        assert type(loop) is type(asyncio.new_event_loop())  # the stock loop, not ours
        assert not isinstance(loop, ScaledEventLoop)
    finally:
        loop.close()


def test_the_scaled_loop_runs_asyncio_sleep_scale_times_faster_on_its_own_clock() -> None:
    clock = Timebase(10.0, time.monotonic_ns())

    async def main() -> tuple[float, float, float, float]:
        loop = asyncio.get_running_loop()
        assert isinstance(loop, ScaledEventLoop)
        t0, wall0 = loop.time(), time.monotonic()
        await asyncio.sleep(1.0)
        slept = loop.time() - t0
        # A timeout scope and call_later are on the same clock.
        fired = asyncio.Event()
        loop.call_later(0.5, fired.set)
        t1 = loop.time()
        with pytest.raises(TimeoutError):
            async with asyncio.timeout(2.0):
                await asyncio.sleep(30.0)
        assert fired.is_set()
        timed_out = loop.time() - t1
        return slept, timed_out, time.monotonic() - wall0, loop.time() - clock.monotonic()

    slept, timed_out, wall, skew = clock.run(main())
    assert 1.0 <= slept < 1.5  # loop.time() advanced the second it slept
    assert 2.0 <= timed_out < 3.0
    # 3 simulated seconds in about 0.3 real ones: never less, and well under the 3 they
    # would take at real time.
    assert 0.29 <= wall < 2.5
    assert abs(skew) < 0.1  # loop.time() is the time base's monotonic clock


def test_threads_sleep_and_wait_in_simulated_seconds() -> None:
    clock = Timebase(20.0, time.monotonic_ns())
    event = threading.Event()
    t0, wall0 = clock.monotonic(), time.monotonic()
    assert clock.wait(event, 2.0) is False  # 0.1 real s
    clock.sleep(2.0)
    assert clock.monotonic() - t0 >= 4.0
    assert 0.19 <= time.monotonic() - wall0 < 3.5
    event.set()
    assert clock.wait(event, 1000.0) is True  # a set event: at once


@pytest.mark.parametrize(
    ("value", "problem"),
    [
        ("fast", "not a number"),
        ("0", "must be in"),
        ("-2", "must be in"),
        ("nan", "must be in"),
        ("inf", "must be in"),
        ("1000", "must be in"),
    ],
)
def test_a_bad_scale_in_the_environment_is_refused(value: str, problem: str) -> None:
    with pytest.raises(InputError, match=f"FACADEBOT_TIME_SCALE: .*{problem}"):
        from_environ({timebase.ENV_SCALE: value})


def test_the_environment_gives_the_scale_and_the_epoch() -> None:
    assert from_environ({}).scale == 1.0
    clock = from_environ({timebase.ENV_SCALE: "2.5", timebase.ENV_EPOCH: "123"})
    assert (clock.scale, clock.epoch_ns) == (2.5, 123)
    assert from_environ(clock.environ()) == clock  # what a child process gets back
    with pytest.raises(InputError, match="FACADEBOT_TIME_EPOCH_NS"):
        from_environ({timebase.ENV_SCALE: "2", timebase.ENV_EPOCH: "soon"})


def test_the_cli_refuses_a_bad_scale_before_running_a_command(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv(timebase.ENV_SCALE, "twice")
    monkeypatch.setattr(timebase, "_process", None)  # read again, from this environment
    assert main(["config", "check", str(ROOT / "config" / "robot.toml")]) == 2
    assert "FACADEBOT_TIME_SCALE: not a number (got 'twice')" in capsys.readouterr().err
