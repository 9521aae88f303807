"""The page's server: aiohttp serves the static page and pushes the page state over a websocket
(every PUSH_EVERY_S) to every open page; ``/state.json`` answers the same state once.

Live, the state comes from a read-only participant of the fleet bus (usvlink.bus.FleetBus with
``read_only``: no vessel, no publisher, no liveliness token), in this process, not the service's:
the control loop pays only for the 2 Hz status samples it publishes anyway. Replay plays a run
log's steps at ``speed`` times their mission clock, then holds the last one for REPLAY_HOLD_S and
starts again.
"""
from __future__ import annotations

import asyncio
import json
import signal
import sys
import time
from importlib import resources
from pathlib import Path

from aiohttp import web

from usvlink.view.picture import LivePage, ReplayPages

PUSH_EVERY_S = 0.2
SEND_TIMEOUT_S = 2.0    # a page that takes longer to take one state is dropped
REPLAY_HOLD_S = 3.0
ASSETS = {"view.js": "application/javascript", "view.css": "text/css"}


class LiveSource:
    """The fleet bus, seen by nobody's control loop."""

    def __init__(self, cfg, connect, listen):
        from usvlink.bus import FleetBus
        from usvlink.bus.access import OPERATOR, access_for
        from usvlink.config import ZenohConfig

        self.describe = f"live: fleet {cfg.fleet} over {', '.join(connect) or 'multicast scouting'}"
        zcfg = ZenohConfig(mode="peer", listen=tuple(listen), connect=tuple(connect),
                           multicast_scouting=cfg.zenoh.multicast_scouting, tls=cfg.zenoh.tls)
        self.bus = FleetBus(zcfg, cfg.fleet, read_only=True, access=access_for(cfg, OPERATOR))
        self.model = LivePage(cfg)

    def open(self) -> None:
        self.bus.open()

    def close(self) -> None:
        self.bus.close()

    def page(self, now: float) -> dict:
        return self.model.page(self.bus.poll(now), now)


class ReplaySource:
    """A recorded run, played in a loop from when the server started."""

    def __init__(self, run_log: Path, speed: float):
        from usvlink.record import read_run_records

        header, steps, _ = read_run_records(run_log)
        self.pages = ReplayPages(header, steps)
        self.speed = speed
        self.t0: float | None = None
        self.describe = f"replay: {run_log} ({len(steps)} steps, {self.pages.duration_s:.1f} s at x{speed:g})"

    def open(self) -> None:
        self.t0 = time.monotonic()

    def close(self) -> None:
        pass

    def page(self, now: float) -> dict:
        period = self.pages.duration_s + REPLAY_HOLD_S * self.speed
        t = ((now - self.t0) * self.speed) % period if period > 0 else 0.0
        return self.pages.page(self.pages.index_at(self.pages.t_s[0] + t))


def make_app(source) -> web.Application:
    app = web.Application()
    static = resources.files("usvlink.view") / "static"
    clients: set = set()
    latest: dict = {"page": None}

    async def index(request):
        return web.Response(text=(static / "index.html").read_text(), content_type="text/html")

    async def asset(request):
        name = request.match_info["name"]
        if name not in ASSETS:
            raise web.HTTPNotFound()
        return web.Response(text=(static / name).read_text(), content_type=ASSETS[name])

    async def state(request):
        return web.json_response(latest["page"] or source.page(time.monotonic()))

    async def socket(request):
        ws = web.WebSocketResponse(heartbeat=10.0)
        await ws.prepare(request)
        clients.add(ws)
        try:
            if latest["page"] is not None:
                await ws.send_str(json.dumps(latest["page"]))
            async for _ in ws:  # the page sends nothing; this waits for it to go
                pass
        finally:
            clients.discard(ws)
        return ws

    async def send(ws, text: str) -> None:
        try:
            await asyncio.wait_for(ws.send_str(text), SEND_TIMEOUT_S)
        except Exception:  # gone or too slow: it reconnects if it is still there
            clients.discard(ws)
            await ws.close()

    async def push():
        while True:
            latest["page"] = source.page(time.monotonic())
            if clients:
                text = json.dumps(latest["page"])
                await asyncio.gather(*(send(ws, text) for ws in list(clients)))
            await asyncio.sleep(PUSH_EVERY_S)

    async def pusher(app):
        task = asyncio.create_task(push())
        yield
        task.cancel()
        for ws in list(clients):
            await ws.close()

    app.router.add_get("/", index)
    app.router.add_get("/state.json", state)
    app.router.add_get("/ws", socket)
    app.router.add_get("/{name}", asset)
    app.cleanup_ctx.append(pusher)
    return app


async def serve(source, host: str, port: int, quiet: bool = False) -> None:
    """Serve until SIGINT or SIGTERM; the address it listens on goes to stderr first."""
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    runner = web.AppRunner(make_app(source), access_log=None)
    await runner.setup()
    try:
        site = web.TCPSite(runner, host, port)
        await site.start()
        bound = site._server.sockets[0].getsockname()[1] if port == 0 else port
        print(f"usvlink view: http://{host}:{bound}/ ({source.describe})", file=sys.stderr, flush=True)
        await stop.wait()
    finally:
        await runner.cleanup()
