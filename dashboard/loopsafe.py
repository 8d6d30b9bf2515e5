"""A thread-safety fix for viser's message buffers (viser 1.1.1, which the project pins below 1.2).

viser's ``AsyncMessageBuffer.push`` sets the buffer's ``asyncio.Event`` straight from the thread
that pushes (the dashboard's render thread, for every scene update), then once more inside the
event loop with ``call_soon_threadsafe``. ``asyncio.Event.set`` walks the event's waiters, which
the loop's thread adds and removes as it waits: the walk from another thread now and then raised
``RuntimeError: deque mutated during iteration`` out of the update (seen in the dashboard's log
during a browser session; one scene update lost, and a line the browser test does not allow).

:func:`install` makes the buffers viser creates use :class:`LoopSafeEvent`, whose ``set`` off
the loop's thread only marks the event set (``is_set()`` true at once, which is what viser sets
it there for) and leaves waking the waiters to the ``call_soon_threadsafe(set)`` that viser
makes after it (at once, or at the end of an ``atomic()`` block). Called before the server is
made; a viser without the names it replaces is left as it is.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging

log = logging.getLogger(__name__)


class LoopSafeEvent(asyncio.Event):
    """An asyncio.Event that may be set from any thread: off its loop's thread, ``set`` marks it
    set without touching the waiters; in the loop, ``set`` wakes them whether or not it was
    marked already (asyncio's returns at once when it is, and the waiters slept on)."""

    def set(self) -> None:
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        bound = getattr(self, "_loop", None)  # (bound by the first wait: asyncio's _LoopBoundMixin)
        self._value = True
        if running is not None and (bound is None or running is bound):
            for fut in self._waiters:  # (what asyncio.Event.set does, in its loop's thread)
                if not fut.done():
                    fut.set_result(True)


def install() -> bool:
    """Have viser's message buffers made from now on use :class:`LoopSafeEvent`; whether it
    could (False: a viser without ``viser.infra._infra.AsyncMessageBuffer``'s
    ``message_event``, left as it is)."""
    try:
        from viser.infra import _infra
    except ImportError:
        return False
    base = getattr(_infra, "AsyncMessageBuffer", None)
    if base is None or not dataclasses.is_dataclass(base) or \
            "message_event" not in {f.name for f in dataclasses.fields(base)}:
        log.info("viser's message buffer is not the one dashboard.loopsafe knows: left as it is")
        return False
    if getattr(base, "_loop_safe", False):
        return True
    init = base.__init__

    def __init__(self, *args, **kwargs) -> None:
        init(self, *args, **kwargs)
        self.message_event = LoopSafeEvent()

    base.__init__ = __init__
    base._loop_safe = True
    return True
