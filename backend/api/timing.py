"""`Server-Timing: app;dur=<ms>` on every response (opt-in, REFPATH_SERVER_TIMING=1): the
time from the request reaching the app to its response starting. Next to a client's own
latency it tells whether a slow answer was slow inside the app (handlers, database) or
before it (uvicorn's event loop queue, the network, the client itself) -- what the load
benchmark (`bench/bench_server.py`) reports. Off by default: it costs little, but a
production server need not tell everybody how long it thinks."""

from __future__ import annotations

from time import perf_counter

from starlette.types import ASGIApp, Message, Receive, Scope, Send


class ServerTiming:
    def __init__(self, app: ASGIApp):
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        t0 = perf_counter()

        async def timed(msg: Message) -> None:
            if msg["type"] == "http.response.start":
                dur = f"app;dur={(perf_counter() - t0) * 1000:.2f}".encode()
                msg = {**msg, "headers": [*msg.get("headers", ()), (b"server-timing", dur)]}
            await send(msg)

        await self.app(scope, receive, timed)
