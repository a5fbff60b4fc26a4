"""Property test of the error path (issue 15, item 1): hostile values at every operation of the
service's own OpenAPI schema, over real TCP, and the answer is never a 5xx and every 4xx carries
a one-line ``detail``.

Schemathesis (tests/integration/test_security.py) generates what the schema allows or just misses; it found
none of the 500s of issue 15, because the values that caused them are not what a schema
suggests. Here every parameter and body field gets values of the kinds that did:
non-finite numbers written as JSON tokens (``NaN``, ``Infinity``, ``1e999``), lone surrogates,
huge numbers and numbers made of other scripts' digits (``²``, ``١٢``, 5000 digits), long names,
NUL and control characters, and wrong types, in bodies, paths, queries and ``Last-Event-ID``.
"""

from __future__ import annotations

import json
import math
from urllib.parse import quote

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.stack import TOKEN, rig_stack

pytestmark = pytest.mark.timeout(600)

EXAMPLES = 40  # per operation: ~15 s for the whole schema on this machine


class Raw(str):
    """A JSON token written as it is (NaN, Infinity, 1e999, a 5000-digit integer)."""


def to_json(v) -> str:
    """JSON text that Python's json.dumps would not write: raw tokens, NaN/Infinity, lone surrogates (as \\uXXXX)."""
    if isinstance(v, Raw):
        return str(v)
    if isinstance(v, float) and not math.isfinite(v):
        return "NaN" if math.isnan(v) else ("Infinity" if v > 0 else "-Infinity")
    if isinstance(v, list):
        return "[" + ",".join(to_json(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ",".join(f"{json.dumps(str(k))}:{to_json(x)}" for k, x in v.items()) + "}"
    return json.dumps(v, ensure_ascii=True)  # a lone surrogate becomes the escape \udXXX


SURROGATE = st.characters(min_codepoint=0xD800, max_codepoint=0xDFFF)
ODD_TEXT = ["²", "١٢٣", "𝟗𝟗", "Ⅻ", "٣" * 30, "9" * 5000, "1" + "0" * 4400, "-" + "9" * 4301, "..", "/", "\x00",
            "a\nb", "%00", "\u202e", "\ufeff", "a/" * 200, "../../etc/passwd", " ", "NaN", "Infinity", "-1", "0",
            "18446744073709551616", "1e999"]
weird_text = st.one_of(
    st.text(SURROGATE, min_size=1, max_size=3),
    st.tuples(st.text(max_size=5), SURROGATE, st.text(max_size=5)).map("".join),
    st.sampled_from(ODD_TEXT),
    st.integers(1, 600).map(lambda n: "x" * n),
    st.integers(1, 300).map(lambda n: "é" * n),
    st.text(max_size=20),
)
weird_number = st.one_of(
    st.sampled_from([Raw(t) for t in ("NaN", "Infinity", "-Infinity", "1e999", "-1e999", "1e400", "9" * 5000,
                                      "-0", "1" + "0" * 400, "1e-400")]),
    st.floats(), st.booleans(), st.integers(-(2**70), 2**70),
)
weird_scalar = st.one_of(weird_text, weird_number, st.none())
weird_value = st.recursive(weird_scalar, lambda c: st.lists(c, max_size=4) | st.dictionaries(weird_text, c, max_size=3),
                           max_leaves=8)


def url_part(text: str) -> str:
    return quote(text.encode("utf-8", "surrogatepass"), safe="")


def header_bytes(text: str) -> bytes:
    """``text`` as the bytes of a header value HTTP can carry (no control characters, no outer blanks)."""
    try:
        raw = text.encode("latin-1")
    except UnicodeEncodeError:
        raw = text.encode("utf-8", "surrogatepass")
    return bytes(b for b in raw if b >= 0x20 and b != 0x7F).strip(b" \t")


def body_strategy(schema: dict, op: dict):
    """A body for ``op``: the schema's fields with hostile values (some left out, one extra), or no object at all."""
    ref = (op.get("requestBody", {}).get("content", {}).get("application/json", {}).get("schema", {}) or {}).get("$ref")
    props = list(schema["components"]["schemas"][ref.rsplit("/", 1)[-1]].get("properties", {})) if ref else []
    fields = st.fixed_dictionaries({}, optional={p: weird_value for p in props})
    return st.one_of(fields, fields.flatmap(lambda d: st.builds(lambda k, v: {**d, k: v}, weird_text, weird_value)),
                     weird_value, st.just(None))


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    with rig_stack(tmp_path_factory.mktemp("hostile_fuzz")) as st_:
        sid = st_.post("/api/sweeps", {"frequencies_hz": [50], "commands_pct": [60], "periods": 6}).json()["id"]
        st_.wait_state(sid, {"done"})
        (st_.tmp / "sweeps").mkdir()
        yield st_


def test_hostile_values_at_every_operation_never_get_a_5xx(stack):
    schema = stack.app.openapi()
    ops = [(path, method.upper(), op) for path, item in schema["paths"].items() for method, op in item.items()]
    assert len(ops) >= 14
    problems: list[str] = []
    codes: dict[str, set[int]] = {}

    for path, method, op in ops:
        params = op.get("parameters", [])
        path_params = [p["name"] for p in params if p["in"] == "path"]
        query_params = [p["name"] for p in params if p["in"] == "query"]
        label = f"{method} {path}"
        codes[label] = set()

        @settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=True,
                  suppress_health_check=list(HealthCheck))
        @given(path_values=st.fixed_dictionaries({p: weird_text for p in path_params}),
               query=st.fixed_dictionaries({}, optional={q: weird_text for q in query_params}),
               body=body_strategy(schema, op), with_token=st.booleans(), last_event_id=weird_text)
        def call(path_values, query, body, with_token, last_event_id):
            url = path
            for name, value in path_values.items():
                url = url.replace("{" + name + "}", url_part(value))
            if query:
                url += "?" + "&".join(f"{k}={url_part(v)}" for k, v in query.items())
            headers = {"Authorization": f"Bearer {TOKEN}"} if with_token else {}
            if header_bytes(last_event_id):
                headers["Last-Event-ID"] = header_bytes(last_event_id)
            content = None
            if method != "GET" and body is not None:
                content = to_json(body).encode("ascii")
                headers["Content-Type"] = "application/json"
            with stack.http.stream(method, url, content=content, headers=headers) as r:
                status = r.status_code
                text = "" if path == "/api/events" and status == 200 else r.read().decode("utf-8", "replace")
            codes[label].add(status)
            where = f"{label} as {url[:120]!r}, body {(content or b'')[:120]!r}"
            if status >= 500 and not (path == "/api/estop" and status == 503 and "could not be delivered" in text):
                problems.append(f"{where}: {status} {text[:200]}")
            elif status >= 400:
                try:
                    detail = json.loads(text).get("detail")
                except (ValueError, AttributeError):
                    detail = None
                if not (isinstance(detail, str) and detail.strip() and "\n" not in detail):
                    problems.append(f"{where}: {status} without a one-line message: {text[:200]}")
            if path == "/api/token/rotate" and status == 200:
                stack.guard.rotate(TOKEN)  # keep the rest of the run authorised
            if path == "/api/sweeps" and method == "POST" and status == 202:
                problems.append(f"{where}: a hostile request started a sweep")

        call()
    stack.post("/api/reset")  # clear the e-stops the run pressed
    print("status codes per operation:", {k: sorted(v) for k, v in codes.items()})
    assert not problems, f"{len(problems)} problems, first ones:\n" + "\n".join(problems[:15])
    # the hostile values reached validation, not just the token check
    assert 422 in codes["POST /api/sweeps"] and 422 in codes["GET /api/sweeps/{sweep_id}"]
    assert 422 in codes["POST /api/sweeps/import"] and 422 in codes["GET /api/events"]
