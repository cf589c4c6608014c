"""The live frames' own WebSocket, one per open tab, beside NiceGUI's socket.io channel.

Why: sending a frame through NiceGUI (``client.run_javascript``) costs a socket.io emit (an
engine.io packet, NiceGUI's outbox, a JavaScript ``eval`` in the browser) and, for the frames
that ask for a reply, a request the server tracks and a reply it parses — the largest part of
the console's CPU at 25 frames/s (its figures: docs/benchmarks.md, "console").  A plain
Starlette WebSocket on the same server (the FastAPI app NiceGUI runs on) carries the
frame's JSON as one text message; the browser hands it to ``freeLive.push``
(:mod:`.livefeed`).  Everything else on the page (labels, buttons, gains, the 3D scene's
set-up) stays on NiceGUI.

Flow control is :class:`~.livefeed.LiveFeed`'s rule: one frame in
``ACK_EVERY`` carries ``"ack": n`` and the browser answers ``n`` on the socket once it has
applied it; at most ``MAX_IN_FLIGHT`` such probes unanswered.

The socket is read-only for the browser (live data out, acknowledgements in): operate actions
stay on the page's token-checked handlers.  A tab's socket is keyed by NiceGUI's client id,
a random id only that tab's page knows; an unknown id is closed with 4404.
"""
from __future__ import annotations

import asyncio

PATH = '/_free_live/{client_id}'
UNKNOWN_TAB = 4404          # WebSocket close code: no open page with that client id


class LiveSocket:
    """One tab's WebSocket as the ``send`` / ``post`` pair :class:`~.livefeed.LiveFeed` takes.

    ``post(text)``: the frame, fire-and-forget.  ``send(text, ack)``: the frame asking for
    acknowledgement ``ack``; the returned awaitable completes when the browser has answered
    (or raises TimeoutError after ``timeout`` s)."""

    def __init__(self, ws, timeout: float = 5.0):
        self.ws = ws
        self.timeout = timeout
        self._waiting: dict[int, asyncio.Future] = {}
        self.bad_replies = 0

    async def post(self, text: str) -> None:
        await self.ws.send_text(text)

    async def send(self, text: str, ack: int) -> None:
        fut = asyncio.get_running_loop().create_future()
        self._waiting[ack] = fut
        try:
            await self.ws.send_text(text)
            await asyncio.wait_for(fut, self.timeout)
        finally:
            self._waiting.pop(ack, None)

    def answered(self, text: str) -> None:
        """A message from the browser: the number of an applied probe."""
        try:
            fut = self._waiting.get(int(text))
        except ValueError:
            self.bad_replies += 1
            return
        if fut is not None and not fut.done():
            fut.set_result(None)

    async def read_replies(self) -> None:
        """Until the socket closes (as a task beside the frame loop)."""
        while True:
            self.answered(await self.ws.receive_text())


async def serve_frames(ws, feed, fps: float, on_tick=None) -> None:
    """Send ``feed``'s frames on ``ws`` at ``fps`` until the socket closes or fails;
    ``on_tick(sent, held)`` after each tick (a frame sent?, ticks held by flow control).

    The frame clock is absolute (``loop.time()``): a late tick is not made up with a burst,
    the next one is due a period after it."""
    link = LiveSocket(ws)
    feed.attach(link.send, link.post)
    loop = asyncio.get_running_loop()
    reader = loop.create_task(link.read_replies())
    period = 1.0 / fps
    due = loop.time()
    try:
        while not reader.done():
            due += period
            delay = due - loop.time()
            if delay < 0:
                due -= delay               # late: the next frame a period after this one
                delay = 0.0
            await asyncio.sleep(delay)
            held = feed.held
            sent = await feed.frame()
            if on_tick is not None:
                on_tick(sent, feed.held - held)
    finally:
        feed.detach()
        reader.cancel()
