"""Every binary endpoint of a demo-like dataset, fetched by many threads in several client
processes at once from a real `refpath serve` (its request thread pool): no answer may be
a 5xx or a dropped connection (numpy's header parse once failed under exactly this load).
One API process: uvicorn's supervisor of several restarts a worker that misses its ping on
a loaded machine, which would test the machine, not the server."""

from __future__ import annotations

import multiprocessing as mp
import time
from collections import Counter

import httpx
import pytest
from binary_routes import binary_route_templates, binary_urls, hammer, start_server, stop_server, write_demo_like
from server_fixtures import *
from server_fixtures import add_user

CLIENT_PROCESSES, THREADS, ROUNDS = 3, 6, 1


def _hammer(args):
    return hammer(*args)


@pytest.mark.slow
@pytest.mark.parametrize("migrated_db_url", ["sqlite"], indirect=True)
def test_every_binary_endpoint_under_concurrent_load(server_settings):
    demo = write_demo_like(server_settings, n=12)
    token = add_user(server_settings, "admin1", "admin")
    proc, base = start_server(server_settings)
    try:
        with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {token}"}, timeout=60) as c:
            found = binary_urls(c.get, demo["dataset"])
            routes = binary_route_templates(c.get("/openapi.json").json())
        # every binary route of the app is among those hammered (a new one must be found too)
        assert {r for r, _ in found} == routes, routes ^ {r for r, _ in found}
        urls = [u for _, u in found]
        t0 = time.monotonic()
        with mp.get_context("spawn").Pool(CLIENT_PROCESSES) as pool:
            results = pool.map(_hammer, [(base, token, urls, THREADS, ROUNDS)] * CLIENT_PROCESSES)
        seconds = time.monotonic() - t0
    finally:
        log = stop_server(proc)
    status = sum((r["status"] for r in results), Counter())
    failures = [f for r in results for f in r["failures"]]
    assert not failures, f"{len(failures)} of {sum(status.values())} answers failed, e.g. {failures[:3]}; log: {log[-3000:]}"
    assert status == {200: len(urls) * CLIENT_PROCESSES * THREADS * ROUNDS}, status
    assert "Traceback" not in log, log[-5000:]
    print(f"FIGURES binary load: {len(urls)} URLs of {len(routes)} routes x {CLIENT_PROCESSES} processes x "
          f"{THREADS} threads = {sum(status.values())} GETs in {seconds:.0f} s, none failed")
