"""The service's event-loop plumbing that the end-to-end tests cannot pin down."""

from __future__ import annotations

import asyncio
import itertools

import pytest

from companion.service import _TimerLoop


def _run(main: object) -> None:
    asyncio.run(asyncio.wait_for(main, 20))  # type: ignore[arg-type]


def test_timer_loop_runs_its_step_after_each_delay_it_returns() -> None:
    async def main() -> None:
        loop = asyncio.get_running_loop()
        times: list[float] = []

        def step() -> float:
            times.append(loop.time())
            return 0.05

        pump = _TimerLoop()
        task = asyncio.create_task(pump.run(step, 0.05))
        t0 = loop.time()
        await asyncio.sleep(0.32)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        assert times and times[0] - t0 >= 0.045  # the first delay
        gaps = [b - a for a, b in itertools.pairwise(times)]
        assert len(gaps) >= 3 and all(g >= 0.045 for g in gaps)

    _run(main())


def test_timer_loop_wake_runs_the_step_at_once_or_at_not_before() -> None:
    async def main() -> None:
        loop = asyncio.get_running_loop()
        times: list[float] = []

        def step() -> float:
            times.append(loop.time())
            return 5.0

        pump = _TimerLoop()
        pump.wake()  # before run(): not lost, the first run comes at once
        task = asyncio.create_task(pump.run(step, 5.0))
        t0 = loop.time()
        await asyncio.sleep(0.05)
        assert len(times) == 1 and times[0] - t0 < 0.04
        # Now the next run is 5 s away: a wake brings it to now ...
        t0 = loop.time()
        pump.wake()
        await asyncio.sleep(0.05)
        assert len(times) == 2 and times[1] - t0 < 0.04
        # ... or to not_before, never later than planned.
        t0 = loop.time()
        pump.wake(not_before=t0 + 0.1)
        pump.wake(not_before=t0 + 3.0)
        await asyncio.sleep(0.3)
        assert len(times) == 3 and 0.095 <= times[2] - t0 < 0.25
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task

    _run(main())


def test_timer_loop_a_wake_during_the_step_runs_it_again_at_once() -> None:
    async def main() -> None:
        loop = asyncio.get_running_loop()
        times: list[float] = []
        pump = _TimerLoop()

        def step() -> float:
            times.append(loop.time())
            if len(times) == 1:
                pump.wake()  # e.g. a session started from within the step
            return 5.0

        task = asyncio.create_task(pump.run(step, 0.0))
        await asyncio.sleep(0.1)
        assert len(times) == 2 and times[1] - times[0] < 0.05
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task

    _run(main())


def test_timer_loop_a_wake_during_the_step_keeps_its_not_before() -> None:
    async def main() -> None:
        loop = asyncio.get_running_loop()
        times: list[float] = []
        pump = _TimerLoop()

        def step() -> float:
            times.append(loop.time())
            if len(times) == 1:
                # A report pushed while the step runs asks for a batch 0.1 s on.
                pump.wake(not_before=loop.time() + 0.1)
            return 5.0

        task = asyncio.create_task(pump.run(step, 0.0))
        await asyncio.sleep(0.3)
        assert len(times) == 2 and 0.095 <= times[1] - times[0] < 0.25
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task

    _run(main())


def test_timer_loop_raises_what_its_step_raised_and_leaves_no_timer_behind() -> None:
    async def main() -> None:
        loop = asyncio.get_running_loop()

        def step() -> float:
            raise RuntimeError("step failed")

        with pytest.raises(RuntimeError, match="step failed"):
            await _TimerLoop().run(step, 0.0)

        pump = _TimerLoop()
        task = asyncio.create_task(pump.run(lambda: 30.0, 0.0))
        await asyncio.sleep(0.05)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        # The 30 s timer was cancelled with the task: nothing live is scheduled that
        # far out (the test's own 20 s bound is the only other timer).
        scheduled = [h for h in loop._scheduled if not h.cancelled()]  # type: ignore[attr-defined]
        assert all(h.when() < loop.time() + 25.0 for h in scheduled)

    _run(main())
