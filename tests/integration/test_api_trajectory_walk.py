"""Every trajectory the API lists for a dataset serves its binary endpoints (poses.bin,
the names of its arrays, each array): the runs' artifacts and the dataset's own truth
(`dataset:truth`, which once answered 404 "invalid artifact kind"), for every role."""

from __future__ import annotations

import numpy as np
import pytest
from binary_routes import write_demo_like
from server_fixtures import *
from server_fixtures import add_dataset_row, bearer

ROLES = ("admin", "supervisor", "submitter", "viewer")


def _shape(r) -> tuple[int, ...]:
    text = r.headers["X-Array-Shape"]
    return tuple(int(x) for x in text.split(",")) if text else ()


@pytest.fixture
def demo(client, server_settings):
    return write_demo_like(server_settings)


@pytest.mark.parametrize("role", ROLES)
def test_every_listed_trajectory_serves_its_arrays(client, tokens, demo, server_settings, role):
    from backend.store import Store

    h, name = bearer(tokens[role]), demo["dataset"]
    listed = client.get(f"/api/datasets/{name}/trajectories", headers=h).json()
    assert sorted(t["id"] for t in listed) == sorted(demo["trajectory_ids"])
    assert {t["kind"] for t in listed} == {"truth", "reference", "baseline", "slam"}
    for t in listed:
        r = client.get(f"/api/trajectories/{t['id']}/poses.bin", headers=h)
        assert r.status_code == 200, (t, r.text)
        assert _shape(r) == (t["n_poses"], 7), t
        assert np.isfinite(np.frombuffer(r.content, "<f8")).all(), t
        r = client.get(f"/api/trajectories/{t['id']}/arrays", headers=h)
        assert r.status_code == 200, (t, r.text)
        names = r.json()["arrays"]
        assert {"poses", "timestamps", "indices"} <= set(names), (t, names)
        for a in names:
            r = client.get(f"/api/trajectories/{t['id']}/arrays/{a}.bin", headers=h)
            assert r.status_code == 200, (t, a, r.text)
            assert len(r.content) == np.prod(_shape(r), dtype=int) * np.dtype(r.headers["X-Array-Dtype"]).itemsize

    # the truth row serves the dataset's own truth, unchanged
    truth_id = next(t["id"] for t in listed if t["kind"] == "truth")
    truth = Store(server_settings.datasets_dir).read_dataset(name, parts=["truth"]).truth
    got = np.frombuffer(client.get(f"/api/trajectories/{truth_id}/poses.bin", headers=h).content, "<f8").reshape(-1, 7)
    np.testing.assert_array_equal(got[:, 0], truth.timestamps)
    np.testing.assert_array_equal(got[:, 1:], truth.poses)
    idx = client.get(f"/api/trajectories/{truth_id}/arrays/indices.bin", headers=h)
    np.testing.assert_array_equal(np.frombuffer(idx.content, "<i8"), truth.indices)
    missing = client.get(f"/api/trajectories/{truth_id}/arrays/particles.bin", headers=h)
    assert missing.status_code == 404 and "has indices, poses, timestamps" in missing.json()["detail"]


def test_hidden_truth_is_neither_listed_nor_served_to_viewers(client, tokens, demo):
    name = demo["dataset"]
    assert client.patch(f"/api/datasets/{name}", headers=bearer(tokens["admin"]), json={"hidden": True}).status_code == 200
    sup = client.get(f"/api/datasets/{name}/trajectories", headers=bearer(tokens["supervisor"])).json()
    truth_id = next(t["id"] for t in sup if t["kind"] == "truth")
    viewer = bearer(tokens["viewer"])
    assert "truth" not in {t["kind"] for t in client.get(f"/api/datasets/{name}/trajectories", headers=viewer).json()}
    for suffix in ("/poses.bin", "/arrays", "/arrays/poses.bin"):
        assert client.get(f"/api/trajectories/{truth_id}{suffix}", headers=viewer).status_code == 404, suffix
        assert client.get(f"/api/trajectories/{truth_id}{suffix}", headers=bearer(tokens["supervisor"])).status_code == 200


def test_a_row_without_arrays_says_why(client, tokens, server_settings):
    _, (tid,) = add_dataset_row(server_settings, name="no-store", kinds=("reference",))
    h = bearer(tokens["admin"])
    for suffix in ("/poses.bin", "/arrays", "/arrays/poses.bin"):
        r = client.get(f"/api/trajectories/{tid}{suffix}", headers=h)
        assert r.status_code == 404 and f"trajectory {tid} has no stored arrays" in r.json()["detail"], r.text
