"""Local stand-ins for the OpenAI and Gemini HTTP APIs, for tests and benchmarks (no network).

``FakeLLMServer`` listens on 127.0.0.1 (a free port) in a daemon thread and answers
chat-completions (``POST /v1/chat/completions``) or ``generateContent``
(``POST /v1beta/models/<model>:generateContent``) requests with canned replies, in
order (the last one repeats). A reply can be text, a refusal, an HTTP error status, a
raw body, or a delay (to trigger the client's time-out). Requests are recorded
(path, headers, JSON body) so tests can check what a client sent. Use it as a context
manager: it stops when the block ends.
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

__all__ = ["FakeLLMServer", "FakeReply"]


@dataclass
class FakeReply:
    """One canned answer.

    Attributes:
        text: the model's text (wrapped in the protocol's response JSON).
        status: HTTP status; not 200 sends ``error_message`` in the protocol's error JSON.
        error_message: the error's message.
        refusal: OpenAI ``message.refusal`` / Gemini ``promptFeedback.blockReason``.
        raw: a raw response body sent as is (status 200).
        delay_s: wait this long before answering.
        finish_reason: OpenAI ``finish_reason`` / Gemini ``finishReason``.
    """

    text: str | None = None
    status: int = 200
    error_message: str = "server error"
    refusal: str | None = None
    raw: bytes | None = None
    delay_s: float = 0.0
    finish_reason: str | None = None


class FakeLLMServer:
    """A local OpenAI- or Gemini-protocol server with canned replies.

    Args:
        protocol: ``"openai"`` or ``"gemini"``.
        replies: the answers, in order (the last repeats).
    """

    def __init__(self, protocol: str, replies: list[FakeReply | str]) -> None:
        if protocol not in ("openai", "gemini"):
            raise ValueError(f"FakeLLMServer: protocol must be openai or gemini, got {protocol!r}")
        if not replies:
            raise ValueError("FakeLLMServer: give at least one reply")
        self.protocol = protocol
        self.replies = [r if isinstance(r, FakeReply) else FakeReply(text=r) for r in replies]
        self.requests: list[dict[str, Any]] = []
        self._lock = threading.Lock()
        self._server: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        """The base URL a client is given (``--base-url``)."""
        if self._server is None:
            raise RuntimeError("FakeLLMServer is not running")
        host, port = self._server.server_address[:2]
        return f"http://{host}:{port}" + ("/v1" if self.protocol == "openai" else "")

    def _next(self) -> FakeReply:
        with self._lock:
            k = min(len(self.requests) - 1, len(self.replies) - 1)
            return self.replies[k]

    def _body(self, r: FakeReply, model: str) -> tuple[int, bytes]:
        if r.status != 200:
            return r.status, json.dumps({"error": {"code": r.status, "message": r.error_message}}).encode()
        if r.raw is not None:
            return 200, r.raw
        if self.protocol == "openai":
            msg: dict[str, Any] = {"role": "assistant", "content": r.text}
            if r.refusal is not None:
                msg = {"role": "assistant", "content": None, "refusal": r.refusal}
            body = {"id": "fake", "object": "chat.completion", "model": model,
                    "choices": [{"index": 0, "message": msg, "finish_reason": r.finish_reason or "stop"}]}
        else:
            if r.refusal is not None:
                body = {"promptFeedback": {"blockReason": r.refusal}}
            else:
                body = {"candidates": [{"content": {"role": "model", "parts": [{"text": r.text or ""}]},
                                        "finishReason": r.finish_reason or "STOP"}], "modelVersion": model}
        return 200, json.dumps(body).encode()

    def __enter__(self) -> FakeLLMServer:
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: Any) -> None:  # quiet
                pass

            def do_POST(self) -> None:  # noqa: N802 - http.server's name
                length = int(self.headers.get("Content-Length", 0))
                raw = self.rfile.read(length)
                try:
                    body = json.loads(raw)
                except json.JSONDecodeError:
                    body = None
                with outer._lock:
                    outer.requests.append({"path": self.path, "headers": dict(self.headers), "body": body})
                ok_path = (self.path.endswith("/chat/completions") if outer.protocol == "openai"
                           else ":generateContent" in self.path)
                r = outer._next()
                if r.delay_s:
                    time.sleep(r.delay_s)
                if not ok_path:
                    status, data = 404, b'{"error": {"message": "no such endpoint"}}'
                else:
                    model = (body or {}).get("model") or self.path.split("models/")[-1].split(":")[0]
                    status, data = outer._body(r, str(model))
                try:
                    self.send_response(status)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(len(data)))
                    self.end_headers()
                    self.wfile.write(data)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client gave up (its time-out)

        self._server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._server.daemon_threads = True
        self._thread = threading.Thread(target=self._server.serve_forever, name="fake-llm", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self._server = None
