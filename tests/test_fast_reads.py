"""Polls of an unchanged store are answered from memory (rig.api.fast_reads): no query beyond
the change check, the same bytes as the route's, and a writer's commit is seen at once."""

from __future__ import annotations

import gzip

import pytest

from tests.stack import rig_stack


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    with rig_stack(tmp_path_factory.mktemp("fast")) as st:
        sid = st.post("/api/sweeps", {"frequencies_hz": [40, 50], "commands_pct": [60], "periods": 6}).json()["id"]
        st.wait_state(sid, {"done"})
        yield st, sid


def _count_queries(monkeypatch, store) -> list[str]:
    calls: list[str] = []
    for name in ("sweep_version", "get_sweep", "get_point", "list_sweeps", "_read"):
        original = getattr(store, name)

        def counted(*a, _name=name, _original=original, **kw):
            calls.append(_name)
            return _original(*a, **kw)

        monkeypatch.setattr(store, name, counted)
    return calls


@pytest.mark.parametrize("path", ["/api/sweeps/{sid}", "/api/sweeps", "/api/sweeps/{sid}/points/1"])
def test_an_unchanged_resource_costs_no_query(finished, monkeypatch, path):
    st, sid = finished
    url = path.format(sid=sid)
    first = st.http.get(url)  # builds (or checks) the cache through the route
    assert first.status_code == 200
    calls = _count_queries(monkeypatch, st.service.store)
    again = st.http.get(url, headers={"If-None-Match": first.headers["etag"]})
    plain = st.http.get(url)
    assert again.status_code == 304 and again.headers["etag"] == first.headers["etag"]
    assert plain.status_code == 200 and plain.content == first.content
    assert calls == []  # only PRAGMA data_version, on a connection of its own


def test_gzip_is_the_same_body_and_a_commit_is_seen_at_once(finished):
    st, sid = finished
    url = f"/api/sweeps/{sid}/points/0"
    zipped = st.http.get(url, headers={"Accept-Encoding": "gzip"})
    raw = st.http.stream("GET", url, headers={"Accept-Encoding": "gzip"})
    with raw as r:
        wire_bytes = b"".join(r.iter_raw())
        assert r.headers["content-encoding"] == "gzip" and "Accept-Encoding" in r.headers["vary"]
    assert gzip.decompress(wire_bytes) == zipped.content == st.http.get(url, headers={"Accept-Encoding": "identity"}).content
    etag = st.http.get(f"/api/sweeps/{sid}").headers["etag"]
    st.rig.store.log_event(sid, "diagnosis", {"cause": "a commit", "summary": "seen at once"})  # the writer's connection
    changed = st.http.get(f"/api/sweeps/{sid}", headers={"If-None-Match": etag})
    assert changed.status_code == 200 and changed.headers["etag"] != etag
    assert changed.json()["diagnosis"]["cause"] == "a commit"


def test_what_the_cache_cannot_answer_goes_to_the_routes(finished):
    st, sid = finished
    assert st.http.get("/api/sweeps/999999").status_code == 404
    assert st.http.get("/api/sweeps/0").status_code == 422
    assert st.http.get(f"/api/sweeps/{sid}/points/99").status_code == 404
    # a query string is the route's (?model= re-simulates): never a cached answer
    assert st.http.get(f"/api/sweeps/{sid}/points/0?model=-1").status_code == 422
