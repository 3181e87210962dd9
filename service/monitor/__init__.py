"""`ptdamp monitor`: a run watched live in a browser, from its own process, read-only on the bus.

state.py is what the page shows, computed from frames with no I/O; server.py the bus thread,
the HTTP and websocket server (aiohttp) and the recorder; static/ the page and the vendored
uPlot it draws with (MIT, static/vendor/uPlot.LICENSE).
"""
