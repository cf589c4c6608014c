"""The live view's feed to one open page: only the new samples, one message per frame.

Each frame (``fps``, 25/s) a tab gets one small JSON message on its own WebSocket
(:mod:`.live_socket`), carrying only the rows appended to the shown channel's buffers since
the previous frame (a cursor per series, :meth:`RollingSeries.since`), the newest time and
window, the readout text (when it changed) and the end cap's rotation (when it changed); the
browser hands it to ``freeLive.push``.  The browser keeps the points of the rolling window,
drops older ones and hands the series to ECharts (``setOption`` with data only: no option set
is rebuilt or re-sent).  A channel or window change, a (re)connected socket and the first
frame send the whole window once (``reset``), thinned to ``RESET_POINTS`` per series.
Nothing new: nothing sent but, when it changed, the readout alone (so a readout over data
that stopped says so).  Paused: nothing sent; on resume the rows since the pause follow
(the ring keeps ``capacity`` rows, 120 s at 50 Hz).

The readout never passes a frozen value for a live one: φ carries the controller's mode
(from ``controller/state``'s last field; ``FAULT: vented`` while the console's VENT ALL
latch holds, else the fault the controller's ``/diagnostics`` gives), and any value not
received for :data:`STALE_AFTER` s says how old it is; either shows the readout in red.

The browser counts applied frames (``freeLive.frames``) and frames ECharts finished
drawing (``freeLive.rendered``): the delivered update rate that the benchmark and the tests
read.  Flow control: one frame in ``ACK_EVERY`` carries ``ack`` and the browser answers it
once applied; a tab has at most ``MAX_IN_FLIGHT`` of these unanswered (a busy browser gets
fewer frames carrying more rows each, never a backlog).  Plain Python + numpy.
"""
from __future__ import annotations

import asyncio
import json
import math

import numpy as np

from free_common.units import PSI

DEG = 180.0 / math.pi
CHARTS = (   # (title, y unit, [(series, column, scale, legend)]) -- one grid each
    ('rotation', '°', [('rotation', 1, DEG, 'φ'), ('reference', 1, DEG, 'φ_d')]),
    ('pressure', 'kPa', [('pressure_cmd', 1, 1e-3, 'command'), ('pressure', 1, 1e-3, 'measured')]),
    ('extension', 'mm', [('extension', 1, 1e3, 's')]),
    ('controller terms', 'kPa', [('terms', 1, 1e-3, 'P'), ('terms', 2, 1e-3, 'I'), ('terms', 3, 1e-3, 'D'),
                                 ('terms', 4, 1e-3, 'FF')]),
)
SERIES = [s for _t, _u, ss in CHARTS for s in ss]
RESET_POINTS = 1500
MAX_IN_FLIGHT = 3     # frames sent and not yet answered by the browser, per tab
ACK_EVERY = 5         # with a ``post`` (fire-and-forget) call: one frame in this many asks for a reply
R_EPS = 1e-3          # end cap: quaternion components changing less than this are not re-sent
READOUT_EVERY = 5     # the readout text is rebuilt every this many frames (5/s at 25 frames/s: read by eye)
STALE_AFTER = 1.0     # s (receive time): a value older than this is marked stale in the readout

# The browser half: keeps the window's points, one ECharts setOption per frame, counts frames.
LIVE_JS = '''<script>
window.freeLive = {
  frames: 0, rendered: 0, now: 0, data: null,
  push(ids, m) {
    if (m.readout !== undefined) {
      const r = document.getElementById('c' + ids.readout);
      if (r) {
        r.textContent = m.readout;
        r.style.color = m.alarm ? '#dc2626' : '';
        r.dataset.alarm = m.alarm ? '1' : '';
      }
    }
    if (!m.series) return;                 // a readout alone: no new samples
    const el = getElement(ids.chart);
    if (!el || !el.chart) return;
    if (!el.chart.__freeCounted) {         // frames ECharts really drew (its 'finished' event)
      el.chart.__freeCounted = true;
      el.chart.on('finished', () => this.rendered++);
    }
    if (m.reset || !this.data || this.data.length !== m.series.length) this.data = m.series.map(() => []);
    m.series.forEach((pts, k) => { const d = this.data[k]; for (const p of pts) d.push(p); });
    const lo = m.now - m.window;
    for (const d of this.data) {
      let i = 0;
      while (i < d.length && d[i][0] < lo) i++;
      if (i) d.splice(0, i);
    }
    this.now = m.now;
    el.chart.setOption({xAxis: Array.from({length: m.grids}, () => ({min: lo, max: m.now})),
                        series: this.data.map(d => ({data: d}))});
    if (m.R) {
      const s = getElement(ids.scene);
      if (s && s.rotate) s.rotate(ids.cap, m.R);
    }
    this.frames++;
  },
  connect(path, ids) {                     // the tab's live socket (live_socket.py)
    const el = typeof getElement === 'function' ? getElement(ids.chart) : null;
    if (!el || !el.chart) { setTimeout(() => this.connect(path, ids), 100); return; }
    const ws = new WebSocket((location.protocol === 'https:' ? 'wss://' : 'ws://') + location.host + path);
    ws.onmessage = (e) => {
      const m = JSON.parse(e.data);
      this.push(ids, m);
      if (m.ack !== undefined) ws.send(String(m.ack));
    };
    ws.onclose = (e) => {                  // 4404: the page is gone (reload it); else reconnect
      this.closed = e.code;
      if (e.code !== 4404) setTimeout(() => this.connect(path, ids), 1000);
    };
  },
};
</script>'''


def chart_options(window: float) -> dict:
    """One ECharts instance, one grid per chart; x is the sample time, labelled relative
    to the newest sample (``freeLive.now``)."""
    n = len(CHARTS)
    h = 100.0 / n
    opts = {'animation': False, 'title': [], 'legend': [], 'grid': [], 'xAxis': [], 'yAxis': [], 'series': []}
    for i, (title, unit, series) in enumerate(CHARTS):
        top = i * h
        opts['title'].append({'text': f'{title} ({unit})', 'top': f'{top:.1f}%', 'left': 55,
                              'textStyle': {'fontSize': 12}})
        opts['legend'].append({'top': f'{top:.1f}%', 'right': 10, 'data': [s[3] for s in series]})
        opts['grid'].append({'left': 55, 'right': 15, 'top': f'{top + 4.5:.1f}%', 'height': f'{h - 9:.1f}%'})
        opts['xAxis'].append({'type': 'value', 'gridIndex': i, 'min': -window, 'max': 0,
                              'axisLabel': {'show': i == n - 1,
                                            ':formatter': 'v => (v - window.freeLive.now).toFixed(1)'}})
        opts['yAxis'].append({'type': 'value', 'gridIndex': i, 'scale': True})
        for _name, _col, _scale, legend in series:
            opts['series'].append({'type': 'line', 'name': legend, 'xAxisIndex': i, 'yAxisIndex': i,
                                   'showSymbol': False, 'data': [], 'lineStyle': {'width': 1.5}})
    return opts


def quat_to_R(w, x, y, z):
    """Rotation matrix of a unit quaternion (for the scene object's rotation)."""
    n = math.sqrt(w * w + x * x + y * y + z * z) or 1.0
    w, x, y, z = w / n, x / n, y / n, z / n
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]


def mode_tag(mode: str, vented: bool = False, fault: str = '') -> str:
    """The controller's mode as the readout shows it beside φ: ``active``, ``waiting``, ``no
    controller``; FAULT with why — ``FAULT: vented`` while the console's VENT ALL latch holds,
    else the controller's fault from its diagnostics message (``FAULT (<why>): ...``), short."""
    if mode != 'FAULT':
        return mode
    if vented:
        return 'FAULT: vented'
    why = ''
    if fault.startswith('FAULT (') and ')' in fault:
        why = fault[len('FAULT ('):fault.rfind('): ') if '): ' in fault else fault.rfind(')')]
        why = why.split(' (')[0].strip()
        if len(why) > 40:
            why = why[:39] + '…'
    return f'FAULT: {why}' if why else 'FAULT'


_READOUT = (('rotation', 'φ', DEG, '°'), ('reference', 'φ_d', DEG, '°'),
            ('pressure_cmd', 'p_cmd', 1 / PSI, ' psi'), ('pressure', 'p', 1 / PSI, ' psi'))


def readout(series, tag: str | None = None, ages: dict | None = None, estimate: str = '') -> tuple[str, bool]:
    """(text, alarm): the newest value of each readout series; φ with the controller's mode
    ``tag`` and which estimate it is (``estimate``, :meth:`free_console.channel.Channel.estimate`)
    beside it; a value not received for :data:`STALE_AFTER` s (``ages``: series ->
    s since its last receipt) marked ``stale``.  ``alarm``: the mode is not ``active`` or a
    value is stale (the page shows the readout in red)."""
    parts, alarm = [], tag is not None and tag != 'active'
    for name, label, scale, unit in _READOUT:
        last = series[name].last()
        notes = [n for n in (tag, estimate) if n] if name == 'rotation' else []
        age = None if ages is None else ages.get(name)
        if last and age is not None and age > STALE_AFTER:
            notes.append(f'stale {age:.0f} s')
            alarm = True
        text = f'{label}={last[1] * scale:7.2f}{unit}' if last else f'{label}=—'
        parts.append(text + (f' ({", ".join(notes)})' if notes else ''))
    return '  '.join(parts), alarm


def readout_text(series, tag: str | None = None, ages: dict | None = None) -> str:
    return readout(series, tag, ages)[0]


SMALL = 64   # rows: a live frame carries a few (50 Hz samples at 25 frames/s); a reset up to RESET_POINTS
# name -> [(index in SERIES, column, scale)]: each buffer's rows are converted once per frame
_BY_NAME: dict = {}
for _k, (_name, _col, _scale, _lg) in enumerate(SERIES):
    _BY_NAME.setdefault(_name, []).append((_k, _col, _scale))


def _points(rows: np.ndarray, col: int, scale: float) -> list:
    """[[t, value·scale], ...] rounded for the page (the reset's thousands of rows: numpy)."""
    if not len(rows):
        return []
    return np.column_stack((np.round(rows[:, 0], 3), np.round(rows[:, col] * scale, 4))).tolist()


def _series_points(rows: np.ndarray, cols, out: list) -> None:
    """``out[k] = [[t, rows[:, col]·scale], ...]`` for each ``(k, col, scale)`` of one buffer.
    A frame's few rows in plain Python, the times rounded once: numpy's per-call overhead
    made this ~40 % of a frame's CPU (cProfile of the page thread)."""
    n = len(rows)
    if n > SMALL:
        for k, col, scale in cols:
            out[k] = _points(rows, col, scale)
        return
    lst = rows.tolist()
    ts = [round(r[0], 3) for r in lst]
    for k, col, scale in cols:
        out[k] = [[t, round(r[col] * scale, 4)] for t, r in zip(ts, lst)]


def _json(m: dict) -> str:
    """The frame's JSON text (~40 µs here; orjson took 3 µs, 0.1 % of a core at 25 frames/s,
    not worth a dependency of its own)."""
    return json.dumps(m, separators=(',', ':'))


class LiveFeed:
    """Per open tab: the cursors into the shown channel's buffers and the last sent state.

    ``buffers``: channel -> :class:`~.buffers.ChannelBuffers` (the node's, shared by all
    tabs); ``view`` is the tab's view dict (``ch``, ``window``, ``paused``); ``status``:
    channel -> (mode tag, {series: s since received}) for the readout (:func:`readout`),
    or None (no mode, no staleness).  A transport
    (:mod:`.live_socket`: the tab's WebSocket) :meth:`attach`-es its ``send(text, ack)``,
    awaitable, complete when the browser has applied the frame and answered ``ack``, and its
    ``post(text)``, awaitable, the frame without a reply.  Each frame is the JSON of
    :meth:`payload`."""

    def __init__(self, buffers: dict, view: dict, status=None):
        self.buffers = buffers
        self.view = view
        self.status = status
        self.send = self.post = None
        self.key = None               # (channel, window) the browser holds
        self.cursor: dict = {}        # series name -> RollingSeries.appended already sent
        self.readout = None
        self.q = None                 # the quaternion the end cap's last rotation was sent for
        self.frames_built = 0
        self.ticks = 0                # payload() calls not paused: the readout's schedule
        self.sent = 0                 # frames sent
        self.timeouts = 0             # probes the browser did not answer in time
        self.held = 0                 # frame ticks skipped: MAX_IN_FLIGHT probes unanswered
        self.in_flight = 0
        self._gen = 0                 # transports attached so far (a detached one's probes are not counted)
        self._tasks: set = set()

    def attach(self, send, post=None) -> None:
        """A (new) transport: the next frame resends the whole window.  Without ``post`` every
        frame asks for a reply; with it, one frame in ACK_EVERY (the flow control's probe):
        each reply is a message the server parses.  At most MAX_IN_FLIGHT probes unanswered,
        so <= MAX_IN_FLIGHT * ACK_EVERY frames in the pipe."""
        self.detach()
        self.send, self.post = send, post
        self.key, self.readout, self.q = None, None, None

    def detach(self) -> None:
        for task in list(self._tasks):
            task.cancel()
        self.send = self.post = None
        self.in_flight = 0
        self._gen += 1

    def payload(self) -> dict | None:
        """The next frame for this tab, or None (paused, or nothing new)."""
        view = self.view
        if view['paused']:
            return None
        self.ticks += 1
        cbuf = self.buffers[view['ch']]
        bufs = cbuf.series
        key = (view['ch'], float(view['window']))
        reset = key != self.key
        new_rows = {}
        for name in {s[0] for s in SERIES}:
            rows, n = bufs[name].since(0 if reset else self.cursor.get(name, 0))
            new_rows[name] = rows
            self.cursor[name] = n
        if not reset and not any(len(r) for r in new_rows.values()):
            # the data stopped: the readout alone, when it changed (its values turn stale)
            if self.ticks % READOUT_EVERY == 0 and self.readout is not None:
                return self._readout(view['ch'], {})
            return None
        ends = [r[-1, 0] for r in new_rows.values() if len(r)]
        now = max(ends) if ends else cbuf.latest_time()
        if now is None:
            return None
        window = key[1]
        if reset:
            for name, rows in new_rows.items():
                rows = rows[rows[:, 0] >= now - window]
                if len(rows) > RESET_POINTS:
                    rows = rows[::-1][::int(math.ceil(len(rows) / RESET_POINTS))][::-1]
                new_rows[name] = rows
            self.key = key
        series = [None] * len(SERIES)
        for name, cols in _BY_NAME.items():
            _series_points(new_rows[name], cols, series)
        m = {'reset': reset, 'now': round(float(now), 3), 'window': window, 'grids': len(CHARTS), 'series': series}
        self.frames_built += 1
        if reset or self.ticks % READOUT_EVERY == 0:
            self._readout(view['ch'], m, force=reset)
        q = bufs['quaternion'].last()
        if q is not None and (self.q is None or reset or max(abs(a - b) for a, b in zip(q[1:], self.q)) > R_EPS):
            self.q = q[1:]
            m['R'] = quat_to_R(*q[1:])
        return m

    def _readout(self, ch, m: dict, force: bool = False) -> dict | None:
        """Add the readout (and its alarm flag) to ``m`` when it changed; ``m``, or None."""
        tag, ages, est = (tuple(self.status(ch)) + ('',))[:3] if self.status is not None else (None, None, '')
        text, alarm = readout(self.buffers[ch].series, tag, ages, est)
        if text == self.readout and not force:
            return m or None
        m['readout'] = self.readout = text
        m['alarm'] = alarm
        return m

    async def frame(self) -> bool:
        """Send the next frame unless ``MAX_IN_FLIGHT`` probes still wait for the browser's
        reply (flow control: a slow or starved browser gets fewer frames carrying more rows
        each, never a growing backlog that would freeze the page; a few frames in flight
        keep the rate up when the round trip is longer than a frame).  True when one was sent."""
        if self.send is None:
            return False
        if self.in_flight >= MAX_IN_FLIGHT:
            self.held += 1
            return False
        m = self.payload()
        if m is None:
            return False
        probe = self.post is None or self.sent % ACK_EVERY == 0
        self.sent += 1
        if not probe:
            await self.post(_json(m))
            return True
        m['ack'] = self.sent
        text = _json(m)
        self.in_flight += 1
        task = asyncio.get_running_loop().create_task(self._send(text, self.sent, self._gen))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return True

    async def _send(self, text: str, ack: int, gen: int) -> None:
        try:
            await self.send(text, ack)
        except TimeoutError:      # the browser did not answer in time: the next frame follows anyway
            self.timeouts += 1
        except Exception:  # noqa: BLE001 - the socket closed meanwhile: the transport detaches
            pass
        finally:
            if gen == self._gen:
                self.in_flight -= 1
