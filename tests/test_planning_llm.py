"""LLM clients against local fake OpenAI / Gemini servers (no network), and the reply parser."""

from __future__ import annotations

import json
import logging
import math
import time

import pytest

from assetmap.planning.fake_llm import FakeLLMServer, FakeReply
from assetmap.planning.llm import GeminiClient, LLMConfig, LLMError, OpenAIClient, make_llm_client
from assetmap.planning.replies import WAYPOINTS_SCHEMA, parse_waypoints

KEY = "sk-test-0123456789-secret"
GOOD = json.dumps({"waypoints": [{"x": 1.0, "y": 2.0, "yaw": 0.5, "note": "the door"},
                                 {"x": 3.0, "y": -1.0, "yaw": 0.0, "note": "the desk"}], "order_matters": False})


@pytest.fixture
def keys(monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", KEY)
    monkeypatch.setenv("GEMINI_API_KEY", KEY)


def client(backend, url, **kw):
    cfg = LLMConfig(backend=backend, model="test-model", base_url=url, retry_backoff_s=0.0, **kw)
    return make_llm_client(cfg)


def test_openai_structured_request_and_reply(keys):
    with FakeLLMServer("openai", [GOOD]) as srv:
        reply = client("openai", srv.url).complete("system text", "user text", WAYPOINTS_SCHEMA)
    assert reply.text == GOOD and reply.structured and reply.attempts == 1 and reply.model == "test-model"
    (req,) = srv.requests
    assert req["path"] == "/v1/chat/completions"
    assert {k.lower(): v for k, v in req["headers"].items()}["authorization"] == f"Bearer {KEY}"
    body = req["body"]
    assert body["model"] == "test-model"
    assert [m["role"] for m in body["messages"]] == ["system", "user"]
    assert body["response_format"]["type"] == "json_schema"
    assert body["response_format"]["json_schema"]["schema"] == WAYPOINTS_SCHEMA


def test_gemini_request_keeps_the_key_out_of_the_url(keys):
    text = GOOD
    with FakeLLMServer("gemini", [text]) as srv:
        reply = client("gemini", srv.url).complete("system text", "user text", WAYPOINTS_SCHEMA)
    assert reply.text == text
    (req,) = srv.requests
    assert req["path"] == "/v1beta/models/test-model:generateContent" and KEY not in req["path"]
    assert {k.lower(): v for k, v in req["headers"].items()}["x-goog-api-key"] == KEY
    gen = req["body"]["generationConfig"]
    assert gen["responseMimeType"] == "application/json"
    assert "additionalProperties" not in json.dumps(gen["responseSchema"])  # Gemini's schema subset
    assert req["body"]["systemInstruction"]["parts"][0]["text"] == "system text"


@pytest.mark.parametrize("backend", ["openai", "gemini"])
def test_missing_key_is_a_clear_error(backend, monkeypatch):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    monkeypatch.delenv("GEMINI_API_KEY", raising=False)
    env = {"openai": "OPENAI_API_KEY", "gemini": "GEMINI_API_KEY"}[backend]
    with FakeLLMServer(backend, [GOOD]) as srv:
        with pytest.raises(LLMError, match=env):
            client(backend, srv.url)
        cls = {"openai": OpenAIClient, "gemini": GeminiClient}[backend]
        assert not cls(LLMConfig(backend=backend, base_url=srv.url)).is_available()
        assert not cls.availability()
    assert srv.requests == []  # nothing was sent


@pytest.mark.parametrize("backend", ["openai", "gemini"])
def test_server_error_is_retried(backend, keys):
    with FakeLLMServer(backend, [FakeReply(status=500), FakeReply(status=503), GOOD]) as srv:
        reply = client(backend, srv.url, max_retries=2).complete("s", "u", WAYPOINTS_SCHEMA)
    assert reply.attempts == 3 and len(srv.requests) == 3


@pytest.mark.parametrize("backend", ["openai", "gemini"])
def test_persistent_500_gives_up_naming_the_model(backend, keys):
    with FakeLLMServer(backend, [FakeReply(status=500, error_message="boom")]) as srv:
        with pytest.raises(LLMError, match=r"test-model.*gave up after 2 attempts.*HTTP 500"):
            client(backend, srv.url, max_retries=1).complete("s", "u")
    assert len(srv.requests) == 2


@pytest.mark.parametrize("backend", ["openai", "gemini"])
def test_timeout_is_bounded(backend, keys):
    with FakeLLMServer(backend, [FakeReply(text=GOOD, delay_s=1.5)]) as srv:
        t = time.perf_counter()
        with pytest.raises(LLMError, match=r"test-model.*no reply within 0.3 s"):
            client(backend, srv.url, timeout_s=0.3, max_retries=1).complete("s", "u")
        assert time.perf_counter() - t < 1.4
    assert len(srv.requests) == 2


@pytest.mark.parametrize("backend", ["openai", "gemini"])
def test_refusal_and_empty_reply(backend, keys):
    with FakeLLMServer(backend, [FakeReply(refusal="I can't help with that"), FakeReply(text="")]) as srv:
        c = client(backend, srv.url, max_retries=0)
        with pytest.raises(LLMError, match=r"test-model.*refused"):
            c.complete("s", "u")
        with pytest.raises(LLMError, match=r"test-model.*empty reply"):
            c.complete("s", "u")


def test_client_error_is_not_retried_and_names_the_model(keys):
    with FakeLLMServer("gemini", [FakeReply(status=404, error_message="model not found")]) as srv:
        with pytest.raises(LLMError, match=r"gemini model 'test-model'.*HTTP 404.*model not found"):
            client("gemini", srv.url).complete("s", "u")
    assert len(srv.requests) == 1


def test_server_without_structured_output_is_asked_again_without_the_schema(keys):
    replies = [FakeReply(status=400, error_message="response_format json_schema is not supported"),
               FakeReply(text="Here you go:\n```json\n" + GOOD + "\n```")]
    with FakeLLMServer("openai", replies) as srv:
        reply = client("openai", srv.url).complete("s", "u", WAYPOINTS_SCHEMA)
    assert not reply.structured
    assert "response_format" in srv.requests[0]["body"] and "response_format" not in srv.requests[1]["body"]
    assert len(parse_waypoints(reply.text, "m").waypoints) == 2


def test_malformed_server_response(keys):
    with FakeLLMServer("openai", [FakeReply(raw=b"<html>gateway</html>"), FakeReply(raw=b'{"choices": []}')]) as srv:
        c = client("openai", srv.url, max_retries=0)
        with pytest.raises(LLMError, match="not JSON"):
            c.complete("s", "u")
        with pytest.raises(LLMError, match="no choices"):
            c.complete("s", "u")


def test_key_never_logged_or_shown(keys, caplog):
    caplog.set_level(logging.DEBUG)
    with FakeLLMServer("openai", [FakeReply(status=500, error_message="boom")]) as srv:
        c = client("openai", srv.url, max_retries=1)
        with pytest.raises(LLMError) as err:
            c.complete("s", "u")
    assert KEY not in str(err.value) and KEY not in caplog.text and KEY not in repr(c)


# --------------------------------------------------------------------------- parser


def test_parser_strict_schema():
    r = parse_waypoints(GOOD, "m")
    assert r.schema_valid and r.order_matters is False
    assert [(w.x, w.y, w.yaw, w.note) for w in r.waypoints] == [(1.0, 2.0, 0.5, "the door"), (3.0, -1.0, 0.0, "the desk")]


def test_parser_tolerates_prose_fences_lists_and_strings():
    prose = 'Sure! The tour:\n```json\n{"waypoints": [{"x": "1.5", "y": 2, "note": "a"}]}\n```\nEnjoy.'
    r = parse_waypoints(prose, "m")
    assert not r.schema_valid and r.waypoints[0].x == 1.5 and r.waypoints[0].yaw is None
    r = parse_waypoints('I suggest [[0, 1], [2, 3, 1.57]] as waypoints.', "m")
    assert [(w.x, w.y, w.yaw) for w in r.waypoints] == [(0, 1, None), (2, 3, 1.57)]
    r = parse_waypoints('{"points": [{"position": [4, 5], "reason": "look"}]}', "m")
    assert (r.waypoints[0].x, r.waypoints[0].y, r.waypoints[0].note) == (4, 5, "look")


def test_parser_marks_bad_entries_one_by_one():
    text = '{"waypoints": [{"x": NaN, "y": 1}, {"x": "abc", "y": 1}, {"y": 2}, "go left", [1, 2, 3, 4], {"x": 1, "y": 1}]}'
    ws = parse_waypoints(text, "m").waypoints
    assert math.isnan(ws[0].x) and ws[0].problem is None  # rejected later, as not finite
    assert "not a number" in ws[1].problem and "missing" in ws[2].problem
    assert "not a waypoint" in ws[3].problem and "4 values" in ws[4].problem and ws[5].problem is None


@pytest.mark.parametrize("text, match", [
    ("", "empty reply"),
    ("   ", "empty reply"),
    ("I am sorry, I cannot plan a route through this building.", "did not reply with JSON"),
    ('{"answer": 42}', "no waypoint list"),
    ('{"waypoints": []}', "empty waypoint list"),
    (json.dumps({"waypoints": [{"x": 0, "y": 0}] * 201}), "201 waypoints"),
])
def test_parser_errors_name_the_model(text, match):
    with pytest.raises(LLMError, match=rf"openai model 'x'.*{match}|{match}"):
        parse_waypoints(text, "openai model 'x'")
    with pytest.raises(LLMError, match="openai model 'x'"):
        parse_waypoints(text, "openai model 'x'")


def test_config_checks():
    with pytest.raises(ValueError, match="backend"):
        LLMConfig(backend="claude")
    with pytest.raises(ValueError, match="timeout_s"):
        LLMConfig(backend="openai", timeout_s=0)
    assert make_llm_client(LLMConfig()) is None
