"""Schemathesis against the server's own OpenAPI schema, on a live server.

Every operation gets generated requests, with a live session's id and token, a live id with a
wrong or no token, or whatever the schema allows: no 5xx, every status, header and body as the
schema declares, and a session streaming next to it all the while loses no frame.
"""

from __future__ import annotations

import traceback
from collections.abc import Iterator
from typing import Any
from urllib.parse import urlencode

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from schemathesis.checks import not_a_server_error, positive_data_acceptance
from schemathesis.specs.openapi.checks import ignored_auth
from websockets.exceptions import ConnectionClosed

from tests.helpers.probes import Watcher
from tests.helpers.server import LiveServer, connect, make_server
from tests.helpers.synthetic import clip_bvh

# Schema-valid is not always valid: a primer's root and rotation counts must agree, a guide
# must not start inside the margin. Those 422s and 409s are the contract (docs/protocol.md).
# The credentials are the security schemes' (a session token, the API key): the test sets them
# itself on each case (a valid, a wrong or no token), and schemathesis counts a credential set
# on a case as one it generated, so it expects a valid token refused (test_api.py checks the
# 401s and 403s exactly).
EXCLUDED = [positive_data_acceptance, ignored_auth]
# The probes answer 503 by design (draining, a dead engine, or, for /readyz, full: this
# server's pool of sessions can fill its measured capacity); their schema says so.
PROBES = ("/livez", "/readyz", "/healthz")
EXAMPLES = 50  # per operation, at most (hypothesis stops early on small inputs)
API_KEY = "fuzz-key"
POOL = 3  # sessions whose ids and tokens the fuzzer uses
CLIP_BVH = clip_bvh(24, 5)


@pytest.fixture(scope="module")
def fuzzed() -> Iterator[LiveServer]:
    # No capacity admission (TEDI_CAPACITY_BUDGET=0): the fuzzer's sessions would fill a slow
    # machine's measured capacity, and the pool's re-creations would get 429s that say
    # nothing about the schema (test_capacity.py tests the admission).
    for live in make_server(max_sessions=24, api_key=API_KEY, capacity_budget=0):
        live.http.headers["X-API-Key"] = API_KEY  # the fixtures' own sessions
        yield live


@pytest.fixture(scope="module")
def pool(fuzzed: LiveServer) -> list[dict[str, Any]]:
    return [fuzzed.create(seed=10 + i) for i in range(POOL)]


CREDENTIALS = st.sampled_from(["valid", "wrong", "none", "generated"])


def _use_session(
    case: Any, fuzzed: LiveServer, pool: list[dict[str, Any]], who: int, how: str
) -> dict[str, Any] | None:
    """Point a session route at pool session `who`, with its token, a wrong one or none (or
    POST /sessions at the API key); the session's status, or None where there is none."""
    if case.operation.path == "/sessions" and how != "generated":
        keys = {"valid": API_KEY, "wrong": "not-the-key"}
        headers = {k: v for k, v in (case.headers or {}).items() if k.lower() != "x-api-key"}
        case.headers = {**headers, **({"X-API-Key": keys[how]} if how in keys else {})}
    if "session_id" not in (case.path_parameters or {}) or how == "generated":
        return None
    session = pool[who]
    status = fuzzed.http.get(f"/sessions/{session['id']}", headers=fuzzed.auth(session))
    if status.is_error:
        pool[who] = session = fuzzed.create(seed=20 + who)  # the fuzzer deleted it
        status = fuzzed.http.get(f"/sessions/{session['id']}", headers=fuzzed.auth(session))
    case.path_parameters["session_id"] = session["id"]
    headers = {k: v for k, v in (case.headers or {}).items() if k.lower() != "authorization"}
    query = {k: v for k, v in (case.query or {}).items() if k != "token"}
    if how == "valid":
        headers["Authorization"] = f"Bearer {session['token']}"
    elif how == "wrong":
        headers["Authorization"] = f"Bearer {'0' * 40}"
    case.headers, case.query = headers, query
    return dict(status.json())


def _steer(case: Any, status: dict[str, Any] | None, data: st.DataObject) -> None:
    """Half the time, make a body reach past validation: a clip of the model's skeleton, and
    a frame near the earliest schedulable one (random ones are all 422 or 409)."""
    body = case.body
    if not isinstance(body, dict) or not data.draw(st.booleans()):
        return
    path = case.operation.path
    clip = body.get("primer") if path == "/sessions" else body
    if isinstance(clip, dict) and path.endswith(("/sessions", "/primer", "/guides")):
        clip.pop("clip", None)
        clip.pop("frames", None)
        clip["bvh"] = CLIP_BVH
    for key in ("frame", "start"):
        if key in body and status is not None:
            body[key] = status["earliest_schedulable"] + data.draw(st.integers(-3, 120))


def _fuzz(operation: Any, fuzzed: LiveServer, pool: list[dict[str, Any]]) -> None:
    @settings(
        max_examples=EXAMPLES,
        deadline=None,
        suppress_health_check=list(HealthCheck),
        database=None,
        derandomize=True,
    )
    @given(case=operation.as_strategy(), data=st.data())
    def run(case: Any, data: st.DataObject) -> None:
        who = data.draw(st.integers(0, POOL - 1))
        how = data.draw(CREDENTIALS)
        _steer(case, _use_session(case, fuzzed, pool, who, how), data)
        probe = case.operation.path in PROBES
        case.call_and_validate(
            excluded_checks=[*EXCLUDED, not_a_server_error] if probe else EXCLUDED
        )

    run()


# schemathesis's own case strategies call `random` now and then, and hypothesis deprecates that
# with a warning that the "error" filter turned into an intermittent failure (of whichever
# operation drew it, then "inconsistent data generation" on replay): not ours to fix
@pytest.mark.filterwarnings(
    "ignore:Do not use the `random` module inside strategies"
    ":hypothesis.errors.HypothesisDeprecationWarning"
)
def test_every_operation_answers_as_its_schema_says_and_no_frame_is_lost(
    fuzzed: LiveServer, pool: list[dict[str, Any]]
) -> None:
    watcher = Watcher(fuzzed.stream_url(fuzzed.create(seed=1)))
    watcher.start()
    api = schemathesis.openapi.from_url(f"{fuzzed.url}/openapi.json")
    failures, labels = [], []
    for result in api.get_all_operations():
        operation = result.ok()
        labels.append(operation.label)
        try:
            _fuzz(operation, fuzzed, pool)
        except (Exception, BaseExceptionGroup) as err:  # all operations run, all failures shown
            detail = "".join(traceback.format_exception(err))[-4000:]  # the sub-exceptions too
            failures.append(f"{operation.label}: {err}\n{detail}")
    assert len(labels) >= 13, labels
    assert not failures, "\n\n".join(failures)
    watcher.finish()


WS_CLOSE_CODES = {4401, 4403, 4404, 4410, 4422}  # what a bad query may get (docs/protocol.md)
QUERY_VALUE = st.one_of(
    st.text(max_size=30),
    st.integers().map(str),
    st.sampled_from(["msgpack", "json", "fast", "realtime", "true", "false", "-1", "0", "1e9"]),
)


def test_stream_query_parameters_get_frames_or_a_documented_close(live: LiveServer) -> None:
    """The stream route is not in the OpenAPI schema: its query is fuzzed here."""
    session = live.create(seed=30)
    keys = st.sampled_from(["token", "format", "positions", "pace", "resume", "other"])

    @settings(max_examples=60, deadline=None, database=None, derandomize=True)
    @given(query=st.dictionaries(keys, QUERY_VALUE, max_size=5), keep_token=st.booleans())
    def run(query: dict[str, str], keep_token: bool) -> None:
        if keep_token:
            query["token"] = session["token"]
        url = f"{live.ws_url}{session['stream']}?{urlencode(query)}"
        with connect(url, open_timeout=10) as ws:
            try:
                for _ in range(3):
                    ws.recv(timeout=10)
            except ConnectionClosed as closed:
                assert closed.rcvd is not None and closed.rcvd.code in WS_CLOSE_CODES, closed

    run()
