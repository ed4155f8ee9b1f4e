"""viser's message buffers, woken only from their event loop's thread (installed by viewer.make_server).

viser (1.1) queues every outgoing message in an ``AsyncMessageBuffer``: one for the broadcast, one per client.
Each client's sender task waits on the buffer's ``message_event`` (an ``asyncio.Event``) when it has sent
everything, then clears it. ``push`` sets that event directly from the thread that pushes (for us: the render
thread, the API's threads, the Foxglove bridge), and again through ``call_soon_threadsafe``. An ``asyncio.Event``
is not thread-safe, and the direct ``set()`` can interleave with the sender's ``wait()`` like this:

1. The sender reads the flag: not set.
2. The pushing thread sets the flag and wakes the waiters. There are none yet.
3. The sender adds itself as a waiter and sleeps.
4. The loop runs the scheduled ``set()``. The flag is already set, so it wakes nobody.

From then on the sender sleeps with the flag set. Every later ``set()`` is a no-op, and only the sender itself
would ever clear the flag. That client's view stops updating for good, while what it sends still arrives.

A CI run on this 2-core host (many threads sharing one interpreter lock) showed what this leaves behind. A
browser test's page kept its chart legends at 64 s while the session ran to 139 s. Every later check of what the
server sends that page failed, while the keys it sent were applied. The race itself was not caught in the act.
The direct ``set()`` also raised "deque mutated during iteration" in the render thread now and then: it iterated
the waiters while the loop changed them. The viewer used to count those errors as harmless.

:func:`install` makes both events of every buffer viser creates a :class:`LoopEvent`. Its ``set()`` called
from any other thread only schedules the set in the loop, so the flag and the waiters are touched only in the
loop's thread, as asyncio requires. Nothing in viser reads the flag synchronously (checked for 1.1.1). The
pushed message is in the buffer either way; it just leaves with the loop's next turn.
"""

from __future__ import annotations

import asyncio

from viser.infra._async_message_buffer import AsyncMessageBuffer

_installed = False


class LoopEvent(asyncio.Event):
    """An asyncio.Event whose ``set()`` may be called from any thread: off ``loop``'s thread it is scheduled
    there (``call_soon_threadsafe``), never run in the caller's."""

    def __init__(self, loop: asyncio.AbstractEventLoop):
        super().__init__()
        self._home = loop

    def set(self) -> None:
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if running is self._home:
            super().set()
            return
        try:
            self._home.call_soon_threadsafe(super().set)
        except RuntimeError:  # the loop is closed (the server stopped): nobody waits any more
            pass


def install() -> None:
    """Make every AsyncMessageBuffer created from now on use LoopEvents (idempotent)."""
    global _installed
    if _installed:
        return
    init = AsyncMessageBuffer.__init__

    def __init__(self, *args, **kwargs):
        init(self, *args, **kwargs)
        self.message_event = LoopEvent(self.event_loop)
        self.flush_event = LoopEvent(self.event_loop)

    AsyncMessageBuffer.__init__ = __init__
    _installed = True
