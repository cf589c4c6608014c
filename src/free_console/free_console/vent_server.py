"""The vent-all button's own door: a tiny HTTP listener in a thread of its own.

A click on VENT ALL must reach the node within milliseconds even when the page server's
event loop is busy drawing charts for several tabs on a loaded machine.  The button
therefore also POSTs to this listener (``/vent``, on the page's address, a port of its
own); its thread only needs the GIL to latch and publish 0 Pa.  Venting needs no token —
anyone may make the bench safe; re-arming does (through the page).  Plain stdlib.
"""
from __future__ import annotations

import os
import sys
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer


class VentServer:
    """``priority`` > 0: the listener's thread (and the threads it starts per request) run
    SCHED_FIFO at that priority (like ``chrt -f``; needs root or CAP_SYS_NICE, else normal
    scheduling and ``fifo_error`` says why), so a loaded machine cannot delay a vent by
    descheduling the console; the rest of the console keeps normal scheduling."""

    def __init__(self, bind: str, on_vent, port: int = 0, priority: int = 0):
        on = on_vent

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):  # noqa: N802 - http.server's naming
                if self.path.split('?')[0] != '/vent':
                    self.send_error(404)
                    return
                msg = on('page (vent listener)')
                body = msg.encode()
                self.send_response(200)
                self.send_header('Content-Type', 'text/plain')
                self.send_header('Access-Control-Allow-Origin', '*')
                self.send_header('Content-Length', str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, *args):
                pass

        ThreadingHTTPServer.address_family = __import__('socket').AF_INET6 if ':' in bind else \
            __import__('socket').AF_INET
        self.httpd = ThreadingHTTPServer((bind, port), Handler)
        self.port = self.httpd.server_address[1]
        self.priority = int(priority)
        self.fifo_error = ''
        self.thread = threading.Thread(target=self._serve, name='console_vent', daemon=True)

    def _serve(self):
        if self.priority > 0:      # threads started from this one (one per request) inherit it
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
            except OSError as exc:
                self.fifo_error = f'vent listener: SCHED_FIFO {self.priority} refused ({exc.strerror}); ' \
                                  'normal scheduling'
                print(f'console: {self.fifo_error}', file=sys.stderr, flush=True)
        self.httpd.serve_forever(poll_interval=0.2)

    def start(self):
        self.thread.start()
        return self

    def stop(self):
        self.httpd.shutdown()
        self.httpd.server_close()
