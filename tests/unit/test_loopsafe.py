"""viser's message buffer sets its asyncio.Event from the pushing thread (the dashboard's render
thread): asyncio.Event.set walks the waiters that the loop's thread adds and removes, and now and
then raised "deque mutated during iteration" out of a scene update (a browser session's log)."""

from __future__ import annotations

import asyncio
import threading

import pytest


class _Untouchable:
    """Waiters a set() from another thread must not walk."""

    def __iter__(self):
        raise AssertionError("walked the waiters off the loop's thread")


def test_a_set_off_the_loop_marks_the_event_and_the_loop_wakes_its_waiters():
    from dashboard.loopsafe import LoopSafeEvent

    loop = asyncio.new_event_loop()
    try:
        ev = LoopSafeEvent()
        woke = []

        async def wait():
            await ev.wait()
            woke.append(True)

        task = loop.create_task(wait())
        loop.run_until_complete(asyncio.sleep(0))  # (the waiter is in)
        waiters, ev._waiters = ev._waiters, _Untouchable()
        thread = threading.Thread(target=ev.set)
        thread.start()
        thread.join(5)
        assert ev.is_set() and not woke  # marked at once, nobody woken from that thread
        ev._waiters = waiters
        loop.call_soon_threadsafe(ev.set)  # what viser does after it
        loop.run_until_complete(asyncio.wait_for(task, 5))
        assert woke == [True]
        plain = asyncio.Event()  # (the walk the plain event does off the loop's thread)
        plain._waiters = _Untouchable()
        with pytest.raises(AssertionError):
            plain.set()
    finally:
        loop.close()


def test_viser_buffers_get_it_once_installed():
    from viser.infra._async_message_buffer import AsyncMessageBuffer

    from dashboard.loopsafe import LoopSafeEvent, install

    assert install() and install()  # (twice: once patched)
    loop = asyncio.new_event_loop()
    try:
        assert isinstance(AsyncMessageBuffer(loop, persistent_messages=False).message_event, LoopSafeEvent)
    finally:
        loop.close()
