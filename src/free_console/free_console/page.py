"""The console page (NiceGUI: FastAPI + WebSockets, ECharts charts and a three.js scene).

Every open page (tab) gets its own view (channel shown, window, pause) and reads the one
shared state of the node (buffers, latch, gains, events), so a second tab sees the same
bench.  Operate buttons run the node's methods in a worker thread (service calls wait for
the executor) and show the node's reply or refusal.  The live charts and the end cap are
fed by :mod:`.livefeed` (only the new samples, one small message per frame and tab); the
labels are sent only when their text changed.
"""
from __future__ import annotations

import html
import json
import math
import time

from fastapi import WebSocket, WebSocketDisconnect
from nicegui import app, run, ui

from free_console import live_socket
from free_console.livefeed import LIVE_JS, LiveFeed, chart_options
from free_console.runs import list_runs, run_curves
from free_console.safety import Refused

LEVEL_CLASS = {0: 'text-green-700', 1: 'text-orange-600 font-bold', 2: 'text-red-600 font-bold',
               3: 'text-red-600 font-bold'}
LABEL_PERIOD = 0.2     # s, banner / gains / experiment labels (sent only when changed)
SCENE_FPS = 10         # the 3D end cap's render rate (software WebGL in a headless browser is costly)


def register(node):
    """Register the page routes for ``node`` (a :class:`~free_console.node.ConsoleNode`)."""
    if node.runs_dir.is_dir():
        app.add_static_files('/runs-files', str(node.runs_dir))
    experiment_names = node.experiment_names()

    def count(sent: bool, held: int) -> None:
        node.frames_sent += sent
        node.frames_held += held

    @app.websocket(live_socket.PATH)
    async def live(ws: WebSocket, client_id: str):
        await ws.accept()
        feed = node.live_feeds.get(client_id)
        if feed is None:
            await ws.close(code=live_socket.UNKNOWN_TAB)
            return
        try:
            await live_socket.serve_frames(ws, feed, node.fps, count)
        except WebSocketDisconnect:      # the tab closed or reloads: it reconnects or is gone
            pass
        except Exception as exc:  # noqa: BLE001 - logged; the page reconnects, the console runs on
            node.get_logger().warning(f'live socket of a tab ended: {exc!r}', throttle_duration_sec=5.0)

    @ui.page('/')
    def index(token: str = ''):
        view = {'ch': min(node.channels), 'window': 10.0, 'paused': False}
        client = ui.context.client
        node.pages += 1
        ui.context.client.on_disconnect(lambda: setattr(node, 'pages', node.pages - 1))
        cred = {'token': token}

        async def act(fn, *args):
            try:
                msg = await run.io_bound(fn, *args)
                result.set_text(msg)
                result.classes(replace='text-green-700')
                ui.notify(msg, type='positive')
            except Refused as exc:
                result.set_text(str(exc))
                result.classes(replace='text-red-600 font-bold')
                ui.notify(str(exc), type='negative')

        with ui.header().classes('items-center bg-slate-800'):
            ui.label('FREE bench console').classes('text-xl')
            banner = ui.label('').classes('text-lg font-bold')
            ui.space()
            if node.guard.required:
                ui.input('operate token', password=True, value=token,
                         on_change=lambda e: cred.__setitem__('token', e.value)).props('dark dense')
            else:
                ui.label('localhost only').classes('text-sm opacity-70')

        with ui.tabs() as tabs:
            t_live = ui.tab('Live')
            t_runs = ui.tab('Runs')
        with ui.tab_panels(tabs, value=t_live).classes('w-full'):
            with ui.tab_panel(t_live):
                ui.add_body_html(LIVE_JS)
                with ui.row().classes('items-center gap-4'):
                    ui.toggle({c: f'/free{c}' for c in node.channels}, value=view['ch'],
                              on_change=lambda e: view.__setitem__('ch', e.value)).props('aria-label=channel')
                    ui.number('window (s)', value=10.0, min=1.0, max=120.0, step=1.0,
                              on_change=lambda e: view.__setitem__(
                                  'window', min(max(float(e.value or 10.0), 1.0), 120.0))).classes('w-28')
                    pause_btn = ui.button('Pause', on_click=lambda: toggle_pause())
                    readout = ui.label('').classes('font-mono')
                with ui.row().classes('w-full no-wrap'):
                    with ui.column().classes('w-3/5'):
                        chart = ui.echart(chart_options(view['window'])).classes('w-full').style(
                            'height: 760px').props('data-chart=live')
                    with ui.column().classes('w-2/5'):
                        scene = ui.scene(width=360, height=220, grid=(10, 10), fps=SCENE_FPS).classes('border')
                        with scene:
                            scene.cylinder(0.3, 0.3, 1.2).rotate(math.pi / 2, 0, 0).move(0, 0, 0.6).material('#888')
                            cap = scene.box(0.9, 0.5, 0.2).move(0, 0, 1.3).material('#d97706')
                        scene.move_camera(x=2.2, y=-2.2, z=2.2, look_at_z=0.6)
                        status = ui.html('').classes('text-sm')
                        with ui.card().classes('w-full'):
                            ui.label('Operate').classes('font-bold')
                            with ui.row().classes('items-end'):
                                sp = ui.input('set-point (°)', value='30').classes('w-28')
                                ui.button('Send set-point', on_click=lambda: act(
                                    node.send_setpoint, view['ch'], sp.value, cred['token']))
                            with ui.row().classes('items-end'):
                                tg = ui.input('target (°)', value='45').classes('w-24')
                                tt = ui.input('move time (s)', value='1.5').classes('w-24')
                                ui.button('Cubic move', on_click=lambda: act(
                                    node.send_trajectory, view['ch'], tg.value, tt.value, cred['token']))
                            gain_inputs = {}
                            with ui.row().classes('items-end'):
                                for g in ('kp', 'ki', 'kd'):
                                    gain_inputs[g] = ui.input(g, value='').classes('w-24')

                                async def apply_gains():
                                    for g, box in gain_inputs.items():
                                        if str(box.value).strip():
                                            await act(node.set_gain, view['ch'], g, box.value, cred['token'])
                                ui.button('Apply gains', on_click=apply_gains)
                            gains_label = ui.label('').classes('font-mono text-xs')
                            with ui.row().classes('items-end'):
                                exp_sel = ui.select(experiment_names, label='experiment',
                                                    value=experiment_names[0] if experiment_names else None
                                                    ).classes('w-40')
                                ui.button('Start', on_click=lambda: act(node.start_experiment, exp_sel.value,
                                                                        cred['token']))
                                ui.button('Stop', on_click=lambda: act(node.stop_experiment, cred['token']))
                            prog_label = ui.label('').classes('text-xs')
                            with ui.row():
                                vent_js = ('() => fetch(`${location.protocol}//${location.hostname}:'
                                           f'{node.vent_server.port}/vent`, {{method: "POST", mode: "no-cors", '
                                           'keepalive: true}).catch(() => {})')
                                ui.button('VENT ALL', on_click=lambda: vent()).props(
                                    'color=red size=xl icon=warning').classes('font-bold').on(
                                    'mousedown', js_handler=vent_js)
                                ui.button('Re-arm', on_click=lambda: act(node.rearm, cred['token'])).props(
                                    'color=grey')
                            result = ui.label('').classes('text-sm')
                        events = ui.html('').classes('text-xs font-mono')
            with ui.tab_panel(t_runs):
                runs_panel = ui.column().classes('w-full')
                run_view = ui.column().classes('w-full')

        def vent():
            msg = node.vent_all('page')     # at once, on the event loop: no worker-thread hop
            result.set_text(msg)
            result.classes(replace='text-red-600 font-bold')

        def toggle_pause():
            view['paused'] = not view['paused']
            pause_btn.set_text('Resume' if view['paused'] else 'Pause')

        node.live_feeds[client.id] = LiveFeed({c: ch.buf for c, ch in node.channels.items()}, view,
                                              status=lambda c: node.channels[c].readout_status())
        client.on_delete(lambda: node.live_feeds.pop(client.id, None))
        ids = {'chart': chart.id, 'readout': readout.id, 'scene': scene.id, 'cap': cap.id}
        path = live_socket.PATH.format(client_id=client.id)
        ui.add_body_html(f'<script>window.addEventListener("load", () => freeLive.connect('
                         f'{json.dumps(path)}, {json.dumps(ids)}))</script>')
        shown = {}

        def set_once(key, el, text, cls=None):
            """Send an element update only when its text or class changed."""
            if shown.get(key) != (text, cls):
                shown[key] = (text, cls)
                el.set_text(text)
                if cls is not None:
                    el.classes(replace=cls)

        def refresh_labels():
            latched = node.latch.latched
            prog = node.program
            set_once('banner', banner, 'VENTED — latched until re-armed' if latched else
                     (prog.progress(time.monotonic()) if prog else ''),
                     'text-lg font-bold ' + ('text-red-400' if latched else 'text-green-300'))
            g = node.channels[view['ch']].gains
            set_once('gains', gains_label, 'controller: ' + ', '.join(f'{k}={v:g}' for k, v in g.items()) if g
                     else 'controller: no parameters yet')
            set_once('prog', prog_label, prog.progress(time.monotonic()) if prog else '')

        def refresh_status():
            lines = []

            def line(text, cls=''):
                lines.append(f'<div class="{cls}">{html.escape(text)}</div>')
            now = time.monotonic()
            for c in node.channels.values():
                mode = c.mode()
                imu_age = now - c.last_rx.get('quaternion', -1e9)
                if mode == 'no controller' and imu_age > 2.0:
                    continue
                cls = 'text-red-600 font-bold' if mode == 'FAULT' or imu_age >= 1.0 else (
                    'text-green-700' if mode == 'active' else 'text-orange-600')
                line(f'{c.ns}: controller {mode}; IMU ' + (
                    'live' if imu_age < 1.0 else f'silent {imu_age:.0f} s' if imu_age < 1e6 else 'none'), cls)
            if node.recorder_count is not None:
                line(f'recorder: {node.recorder_count} messages, bag {node.bag_path or "?"}',
                     'text-green-700' if now - node.recorder_rx < 2.0 else 'text-red-600 font-bold')
            else:
                line('recorder: not running', 'text-orange-600')
            for name, (level, message, rx) in sorted(node.diagnostics.items()):
                stale = now - rx > 5.0
                line(f'{name}: {message}' + (' (stale)' if stale else ''),
                     'text-red-600 font-bold' if stale else LEVEL_CLASS.get(level, ''))
            line('nodes: ' + ', '.join(node.nodes), 'text-xs opacity-70')
            status.set_content('<div class="font-bold">Status</div>' + ''.join(lines))
            events.set_content(''.join(f'<div>{html.escape(e)}</div>' for e in node.events[-8:][::-1]))

        def show_runs():
            runs_panel.clear()
            with runs_panel:
                ui.button('Refresh', on_click=show_runs)
                rs = list_runs(node.runs_dir)
                if not rs:
                    ui.label(f'no runs under {node.runs_dir}')
                for r in rs:
                    with ui.card().classes('w-full'):
                        with ui.row().classes('items-center'):
                            ui.label(r.name).classes('font-bold')
                            ui.label(r.figures()).classes('text-xs')
                            if r.bag is not None:
                                ui.button('Open', on_click=lambda r=r: open_run(r)).props('dense')
                        if r.plot is not None:
                            ui.image(f'/runs-files/{r.name}/plot.png').classes('w-96')

        async def open_run(r):
            run_view.clear()
            try:
                curves = await run.io_bound(run_curves, r)
            except Exception as exc:  # noqa: BLE001 - unreadable bag: say so on the page
                with run_view:
                    ui.label(f'{r.name}: cannot read the bag: {exc}').classes('text-red-600')
                return
            with run_view:
                ui.label(f'{r.name}: curves from the bag').classes('font-bold')
                for keys, unit in ((('rotation_deg', 'reference_deg'), '°'),
                                   (('pressure_cmd_kpa', 'pressure_kpa'), 'kPa'), (('extension_mm',), 'mm')):
                    present = [k for k in keys if k in curves]
                    if not present:
                        continue
                    ui.echart({'animation': False, 'legend': {}, 'tooltip': {'trigger': 'axis'},
                               'xAxis': {'type': 'value', 'name': 't (s)'},
                               'yAxis': {'type': 'value', 'scale': True, 'name': unit},
                               'series': [{'type': 'line', 'name': k, 'showSymbol': False,
                                           'data': [[round(t, 4), round(y, 4)] for t, y in zip(*curves[k])]}
                                          for k in present]}).classes('w-full h-64')

        tabs.on_value_change(lambda e: show_runs() if e.value == 'Runs' else None)
        # the live frames go on the tab's own socket (live_socket); one NiceGUI timer per page
        # for the labels (sent only when changed), the status every 1 s
        ticks = {'n': 0}
        status_every = max(1, round(1.0 / LABEL_PERIOD))

        def tick():
            n = ticks['n'] = ticks['n'] + 1
            refresh_labels()
            if n % status_every == 0:
                refresh_status()
        ui.timer(LABEL_PERIOD, tick)
        refresh_status()
