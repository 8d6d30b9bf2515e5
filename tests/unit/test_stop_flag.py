"""StopFlag: what every process's SIGINT/SIGTERM handler sets."""

import os
import signal
import threading
import time

from agents.transport import StopFlag


def test_the_handler_does_not_block_when_the_signal_lands_inside_wait():
    """A signal handler runs in the main thread, possibly while that thread is inside
    StopFlag.wait() holding the event's (non-reentrant) lock. Event.set() in the handler then
    waited for itself for ever: a router stayed up an hour after its launcher was SIGKILLed.
    Here the lock is held the way wait() holds it, and the handler must still return."""
    flag = StopFlag(install=False)
    returned = threading.Event()

    def interrupted_inside_wait():
        with flag.event._cond:  # what Event.wait holds around its own wait
            flag._handler(signal.SIGTERM, None)
            returned.set()

    worker = threading.Thread(target=interrupted_inside_wait, daemon=True)
    worker.start()
    assert returned.wait(2.0), "the handler blocked on the lock its own thread holds"
    worker.join(2.0)
    assert flag and flag.is_set() and flag.signalled == signal.SIGTERM
    assert flag.wait(2.0) and flag.event.wait(2.0)  # and every waiter on the event is woken


def test_a_real_signal_stops_a_waiting_main_thread_quickly():
    flag = StopFlag()
    try:
        threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGTERM)).start()
        t0 = time.monotonic()
        while not flag.wait(0.05):
            assert time.monotonic() - t0 < 5
        assert flag.signalled == signal.SIGTERM and time.monotonic() - t0 < 2
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
