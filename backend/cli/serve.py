"""`refpath serve`: the REST API (and the built UI) with uvicorn; `refpath worker`: a
Dask worker for an existing scheduler."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    @app.command()
    def serve(host: str = typer.Option(None, help="address to listen on (default: settings, 127.0.0.1)"),
              port: int = typer.Option(None, help="port (default: settings, 8000)"),
              no_jobs: bool = typer.Option(False, "--no-jobs", help="do not start or connect a Dask cluster"),
              secure_cookies: bool = typer.Option(False, "--secure-cookies",
                                                  help="mark the session cookie Secure (behind an HTTPS proxy)"),
              log_level: str = typer.Option("info")) -> None:
        """Run the server: migrate the database, start (or connect to REFPATH_SCHEDULER) the Dask
        cluster, serve /api and, when built, frontend/dist at /."""
        import uvicorn

        from ..api.app import ApiConfig, create_app
        from ..settings import get_settings

        s = get_settings()
        app_ = create_app(s, ApiConfig(start_executor=not no_jobs, cookie_secure=secure_cookies))
        # Keep-alive above uvicorn's 5 s: busy clients (and proxies) reuse their connections.
        uvicorn.run(app_, host=host or s.host, port=port or s.port, log_level=log_level, timeout_keep_alive=30)

    @app.command()
    def worker(scheduler: str = typer.Argument(None, help="scheduler address (default: REFPATH_SCHEDULER)"),
               nthreads: int = typer.Option(1, help="threads per worker (jobs are CPU-bound)")) -> None:
        """Run a Dask worker for refpath's jobs (the same as `dask worker ADDRESS`)."""
        import asyncio

        from distributed import Worker

        from ..settings import get_settings
        from ._common import fail

        address = scheduler or get_settings().scheduler
        if not address:
            fail("give the scheduler address or set REFPATH_SCHEDULER=tcp://host:8786")

        async def run() -> None:
            async with Worker(address, nthreads=nthreads) as w:
                await w.finished()

        asyncio.run(run())
