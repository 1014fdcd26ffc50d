"""The service's event-loop plumbing that the end-to-end tests cannot pin down."""

from __future__ import annotations

import asyncio

from companion.service import _Waker


def test_waker_sleeps_until_the_deadline_or_a_wake_whichever_first() -> None:
    async def main() -> None:
        loop = asyncio.get_running_loop()
        waker = _Waker()
        t0 = loop.time()
        await waker.sleep(0.05)
        assert 0.045 <= loop.time() - t0 < 1.0  # the deadline

        async def wake_soon() -> None:
            await asyncio.sleep(0.02)
            waker.wake()

        t0 = loop.time()
        async with asyncio.TaskGroup() as tg:
            tg.create_task(wake_soon())
            await waker.sleep(5.0)
        assert loop.time() - t0 < 1.0  # the wake, long before the deadline

        waker.wake()  # before the sleep: not lost
        t0 = loop.time()
        await waker.sleep(5.0)
        assert loop.time() - t0 < 0.5
        # ... and used up: the next sleep runs to its deadline again.
        t0 = loop.time()
        await waker.sleep(0.05)
        assert loop.time() - t0 >= 0.045

    asyncio.run(asyncio.wait_for(main(), 20))


def test_waker_leaves_no_timer_behind_when_woken() -> None:
    async def main() -> None:
        loop = asyncio.get_running_loop()
        waker = _Waker()
        loop.call_soon(waker.wake)
        await waker.sleep(30.0)
        # The 30 s timer was cancelled: nothing live is scheduled that far out (the
        # test's own 20 s bound is the only other timer).
        scheduled = [h for h in loop._scheduled if not h.cancelled()]  # type: ignore[attr-defined]
        assert all(h.when() < loop.time() + 25.0 for h in scheduled)

    asyncio.run(asyncio.wait_for(main(), 20))
