"""A server process builds its routes at start-up, not in its first requests."""

from __future__ import annotations

import fastapi.routing
import pytest
from server_fixtures import *
from server_fixtures import make_client


@pytest.mark.parametrize("build", [False, True])
def test_routes_are_built_before_the_first_request(server_settings, monkeypatch, build):
    built = []
    original = fastapi.routing._EffectiveRouteContext.from_api_route

    def counting(*a, **k):
        built.append(1)
        return original(*a, **k)

    with make_client(server_settings, build_routes_on_start=build) as c:
        monkeypatch.setattr(fastapi.routing._EffectiveRouteContext, "from_api_route", staticmethod(counting))
        assert c.get("/api/health").status_code == 200
        assert c.get("/api/datasets").status_code == 401
    # without the build the first requests build the routers they pass through (dozens of routes)
    assert (len(built) == 0) if build else (len(built) > 10), len(built)
