"""The live frames' WebSocket (console/live_socket.py) over Starlette's real WebSocket stack.

Starlette's TestClient runs the ASGI app in-process and speaks the WebSocket protocol to
it, so these tests see what a browser's socket receives: JSON text frames, the probe's
``ack`` answered on the same socket, and flow control when the answers stop."""
from __future__ import annotations

import json
import math
import threading

from free_console.buffers import ChannelBuffers
from free_console.live_socket import LiveSocket, serve_frames
from free_console.livefeed import ACK_EVERY, MAX_IN_FLIGHT, SERIES, LiveFeed
from starlette.applications import Starlette
from starlette.routing import WebSocketRoute
from starlette.testclient import TestClient

FPS = 50.0
K_ROT = [s[0] for s in SERIES].index('rotation')


def _app(feed, ticks):
    async def endpoint(ws):
        await ws.accept()
        try:
            await serve_frames(ws, feed, FPS, lambda sent, held: ticks.append((sent, held)))
        except Exception:  # noqa: BLE001 - the client closed: as the console's route does
            pass
    return Starlette(routes=[WebSocketRoute('/live', endpoint)])


def _feed_with(n_rows: int):
    buf = ChannelBuffers(0)
    for k in range(n_rows):
        buf.add('rotation', k * 0.02, math.radians(k))
    return buf, LiveFeed({0: buf}, {'ch': 0, 'window': 10.0, 'paused': False})


def test_frames_arrive_as_json_and_probes_are_answered():
    buf, feed = _feed_with(100)
    ticks = []
    with TestClient(_app(feed, ticks)) as client, client.websocket_connect('/live') as ws:
        first = json.loads(ws.receive_text())
        assert first['reset'] and first['ack'] == 1                 # the first frame: the window, a probe
        assert [p[0] for p in first['series'][K_ROT]][:2] == [0.0, 0.02]
        assert len(first['series'][K_ROT]) == 100
        ws.send_text(str(first['ack']))
        got = []
        for k in range(100, 100 + 3 * ACK_EVERY):                   # one new row per frame tick
            buf.add('rotation', k * 0.02, math.radians(k))
            m = json.loads(ws.receive_text())
            got += [p[0] for p in m['series'][K_ROT]]
            if 'ack' in m:
                ws.send_text(str(m['ack']))
            if len(got) >= 2 * ACK_EVERY:
                break
        assert got == [round(k * 0.02, 3) for k in range(100, 100 + len(got))]   # every row, in order, once
        ws.send_text('not a number')                                 # counted, not fatal
        buf.add('rotation', 9.0, 0.0)
        assert json.loads(ws.receive_text())['series'][K_ROT][-1][0] == 9.0
    assert feed.send is None                                          # detached when the socket closed


def test_unanswered_probes_hold_the_frames_then_the_rows_follow_together():
    buf, feed = _feed_with(1)
    ticks = []
    stop = threading.Event()
    with TestClient(_app(feed, ticks)) as client, client.websocket_connect('/live') as ws:
        frames = [json.loads(ws.receive_text())]
        k = 1

        def producer():                      # a row per 20 ms, like the recorder's 50 Hz feed
            nonlocal k
            while not stop.wait(0.02):
                buf.add('rotation', k * 0.02, 0.0)
                k += 1
        t = threading.Thread(target=producer, daemon=True)
        t.start()
        bound = (MAX_IN_FLIGHT - 1) * ACK_EVERY + 1
        while len(frames) < bound:            # the browser applies nothing: no answers
            frames.append(json.loads(ws.receive_text()))
        assert [('ack' in m) for m in frames] == [i % ACK_EVERY == 0 for i in range(bound)]
        deadline = len(ticks) + 10
        while len(ticks) < deadline:          # ten more ticks: all held, none sent
            stop.wait(0.02)
        assert feed.in_flight == MAX_IN_FLIGHT and feed.held >= 5
        for m in frames:                      # the browser catches up: every probe answered
            if 'ack' in m:
                ws.send_text(str(m['ack']))
        m = json.loads(ws.receive_text())
        stop.set()
        t.join()
        times = [p[0] for p in m['series'][K_ROT]]
        assert len(times) >= 5                # the held rows, together, in the next frame
        last_before = frames[-1]['series'][K_ROT][-1][0]
        assert times[0] == round(last_before + 0.02, 3)                # nothing lost between


def test_an_answer_for_no_probe_is_ignored_and_counted():
    class _Ws:
        pass
    link = LiveSocket(_Ws())
    link.answered('7')            # no probe 7 waiting: nothing happens
    link.answered('x')
    assert link.bad_replies == 1
