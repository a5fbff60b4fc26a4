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
    # the facade's reads, and every read transaction of the connection layer under them
    for target, name in [(store, n) for n in ("sweep_version", "get_sweep", "get_point", "list_sweeps")] + [
            (store.db, "read")]:
        original = getattr(target, name)

        def counted(*a, _name=name, _original=original, **kw):
            calls.append(_name)
            return _original(*a, **kw)

        monkeypatch.setattr(target, name, counted)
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


def test_a_crowd_polling_after_a_commit_costs_one_rebuild(finished, monkeypatch):
    """Every commit changes the change token; the polls that arrive while the first one
    revalidates share its answer (one revalidation per change, not one per reader, and none
    through the routes), and each gets the new version."""
    import asyncio
    import time

    import httpx

    st, sid = finished
    url = f"/api/sweeps/{sid}"
    n = 40

    async def crowd():
        limits = httpx.Limits(max_connections=n, max_keepalive_connections=n)
        async with httpx.AsyncClient(base_url=st.url, timeout=30, limits=limits) as client:
            warm = await asyncio.gather(*(client.get(url) for _ in range(n)))  # n connections, kept alive
            old = warm[0].headers["etag"]
            st.rig.store.log_event(sid, "diagnosis", {"cause": "a commit", "summary": "one rebuild"})
            rebuilt: list[int] = []
            original = st.service.sweep_json

            def slow_rebuild(i):  # a slow rebuild: the whole crowd arrives while it runs
                rebuilt.append(i)
                time.sleep(0.5)
                return original(i)

            monkeypatch.setattr(st.service, "sweep_json", slow_rebuild)
            answers = await asyncio.gather(*(client.get(url, headers={"If-None-Match": old}) for _ in range(n)))
            return old, rebuilt, answers

    old, rebuilt, answers = asyncio.run(crowd())
    assert {r.status_code for r in answers} == {200}
    assert len({r.headers["etag"] for r in answers}) == 1 and answers[0].headers["etag"] != old
    assert all(r.json()["diagnosis"]["summary"] == "one rebuild" for r in answers)
    assert rebuilt == [sid]


def test_health_answers_from_the_last_status_while_the_rig_process_is_busy(finished, monkeypatch):
    """A crowd polling health does not queue behind a slow status query of the rig process: the
    first poll after the status expired asks (and waits), the others get the last status (at
    most RIG_STATUS_STALE_S old) while it asks, and only one query is made."""
    import threading
    import time

    from rig.protocol import wire

    st, _ = finished
    svc = st.service
    svc.rig_status()  # a status to fall back on
    released, asked = threading.Event(), []
    original = svc.channel.call

    def busy_rig(call, *a, **kw):
        if isinstance(call, wire.StatusQuery):
            asked.append(time.monotonic())
            assert released.wait(10), "the status query was never released"
        return original(call, *a, **kw)

    monkeypatch.setattr(svc.channel, "call", busy_rig)
    time.sleep(svc.RIG_STATUS_TTL_S * 1.5)  # the status is past its TTL, well within the stale bound
    first: list = []
    asking = threading.Thread(target=lambda: first.append(st.http.get("/api/health", timeout=15)))
    asking.start()
    try:
        deadline = time.monotonic() + 10
        while not asked and time.monotonic() < deadline:
            time.sleep(0.01)
        assert asked, "the first poll did not ask the rig process"
        others = [st.http.get("/api/health", timeout=5) for _ in range(10)]  # would time out if they waited
        assert not first, "the first poll did not wait for the rig process's answer"
    finally:
        released.set()
        asking.join(15)
    assert {r.status_code for r in others} == {200} and first[0].status_code == 200
    assert len(asked) == 1  # one query for the eleven polls


def test_after_an_estop_health_shows_the_new_state_not_the_cached_one(finished, monkeypatch):
    """A command of this process (here the e-stop) expires the cached status: the next health
    poll asks the rig process instead of answering from the status before the command."""
    from rig.protocol import wire

    st, _ = finished
    svc = st.service
    svc.rig_status()
    asked = []
    original = svc.channel.call
    monkeypatch.setattr(svc.channel, "call",
                        lambda call, *a, **kw: (asked.append(1) if isinstance(call, wire.StatusQuery) else None) or original(call, *a, **kw))
    try:
        assert st.http.post("/api/estop").status_code == 200
        h = st.http.get("/api/health").json()
        assert asked, "health answered from the status cached before the e-stop"
        assert h["plc"]["estop_active"] or h["plc"]["state"] == "fault"
    finally:
        assert st.post("/api/reset").status_code == 200
