"""LLM clients over plain HTTP: OpenAI chat completions (any compatible server) and Gemini.

``LLMClient`` is the protocol the planner uses: ``is_available()`` says whether the
client can run (its API key is set), ``complete(system, user, schema)`` returns the
model's text. Backends follow the project's pattern: asking for one that cannot run
is a clear error naming what is missing; nothing is installed or fetched.

- ``OpenAIClient``: ``POST {base_url}/chat/completions`` with ``Authorization: Bearer``;
  structured output as ``response_format: {"type": "json_schema", ...}``. Any
  OpenAI-compatible server works (``--base-url``: vLLM, Ollama, llama.cpp ...); a
  server that rejects the schema option (HTTP 400) is asked once more without it and
  the reply goes to the tolerant parser.
- ``GeminiClient``: ``POST {base_url}/v1beta/models/{model}:generateContent`` with the
  key in the ``x-goog-api-key`` header (never in the URL); structured output as
  ``responseMimeType: application/json`` + ``responseSchema``.

Keys come only from ``OPENAI_API_KEY`` / ``GEMINI_API_KEY`` and are never logged or
put in an error message. Each request has a time-out; connection errors, time-outs,
HTTP 429 and 5xx are retried a bounded number of times with exponential back-off.
A refusal, a blocked prompt or an empty or malformed response raises
:class:`LLMError` (a ``ValueError``) naming the backend and the model.
"""

from __future__ import annotations

import json
import logging
import os
import time
import urllib.error
import urllib.request
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

log = logging.getLogger(__name__)

__all__ = [
    "BACKENDS",
    "GeminiClient",
    "LLMClient",
    "LLMConfig",
    "LLMError",
    "LLMReply",
    "OpenAIClient",
    "make_llm_client",
]

BACKENDS = ("none", "openai", "gemini")
DEFAULT_MODELS = {"openai": "gpt-4o-mini", "gemini": "gemini-2.5-flash"}
DEFAULT_URLS = {"openai": "https://api.openai.com/v1", "gemini": "https://generativelanguage.googleapis.com"}
KEY_ENV = {"openai": "OPENAI_API_KEY", "gemini": "GEMINI_API_KEY"}


class LLMError(ValueError):
    """An LLM request that failed or a reply that cannot be used (names the model)."""


@dataclass
class LLMReply:
    """One model reply.

    Attributes:
        text: the reply's text.
        model: the model that answered (as the server reports it, else as asked).
        finish_reason: the server's finish / stop reason, when it gives one.
        structured: whether the request carried the JSON schema (structured output).
        attempts: HTTP attempts it took.
    """

    text: str
    model: str
    finish_reason: str | None = None
    structured: bool = False
    attempts: int = 1


@runtime_checkable
class LLMClient(Protocol):
    """What the planner needs from a language model."""

    name: str
    model: str

    def is_available(self) -> bool:
        """Whether the client can run here (its key is set)."""
        ...

    def complete(self, system: str, user: str, schema: dict[str, Any] | None = None) -> LLMReply:
        """The model's reply to a system + user prompt; with ``schema``, ask for JSON matching it."""
        ...


@dataclass
class LLMConfig:
    """Which language model answers, and how it is called."""

    backend: str = "none"
    """none (the LLM-free planner), openai (any OpenAI-compatible server) or gemini."""
    model: str | None = None
    """Model name (default: gpt-4o-mini for openai, gemini-2.5-flash for gemini)."""
    base_url: str | None = None
    """Server URL (default: the backend's public API; e.g. http://localhost:11434/v1 for Ollama)."""
    timeout_s: float = 60.0
    """Time-out of one HTTP request, seconds."""
    max_retries: int = 2
    """Retries after a connection error, a time-out, HTTP 429 or 5xx."""
    retry_backoff_s: float = 1.0
    """First back-off between retries (doubles each time), seconds."""
    temperature: float = 0.2
    """Sampling temperature."""
    max_output_tokens: int = 8192
    """Longest reply, tokens."""

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"LLMConfig: backend must be one of {BACKENDS}, got {self.backend!r}")
        if not self.timeout_s > 0:
            raise ValueError(f"LLMConfig: timeout_s must be positive, got {self.timeout_s}")
        if self.max_retries < 0:
            raise ValueError(f"LLMConfig: max_retries must be >= 0, got {self.max_retries}")


class _HTTPClient:
    """Shared HTTP, retries and error wording."""

    name = ""

    def __init__(self, config: LLMConfig) -> None:
        self.config = config
        self.model = config.model or DEFAULT_MODELS[self.name]
        self.base_url = (config.base_url or DEFAULT_URLS[self.name]).rstrip("/")
        if not self.base_url.startswith(("http://", "https://")):
            raise ValueError(f"{self.name}: base URL must start with http:// or https://, got {self.base_url!r}")
        self.key_env = KEY_ENV[self.name]

    def __repr__(self) -> str:  # never shows the key
        return f"{type(self).__name__}(model={self.model!r}, base_url={self.base_url!r})"

    @property
    def who(self) -> str:
        return f"{self.name} model {self.model!r}"

    def is_available(self) -> bool:
        return bool(os.environ.get(self.key_env, "").strip())

    @classmethod
    def availability(cls, config: LLMConfig | None = None) -> Any:
        """An :class:`assetmap.backends.Availability`: whether the key is set, and the hint if not."""
        from assetmap.backends import Availability

        env = KEY_ENV[cls.name]
        if os.environ.get(env, "").strip():
            return Availability(True)
        return Availability(False, f"{env} is not set", f"export {env}=... (read from the environment only)")

    def _key(self) -> str:
        key = os.environ.get(self.key_env, "").strip()
        if not key:
            raise LLMError(f"{self.who}: {self.key_env} is not set (the {self.name} backend reads its API key "
                           f"from the environment only; export {self.key_env}=... or use --llm none)")
        return key

    def _post(self, url: str, headers: dict[str, str], body: dict[str, Any]) -> tuple[dict[str, Any], int]:
        """POST JSON with retries; the decoded JSON response and the attempts it took."""
        data = json.dumps(body).encode("utf-8")
        cfg = self.config
        last = ""
        for attempt in range(cfg.max_retries + 1):
            if attempt:
                time.sleep(cfg.retry_backoff_s * 2 ** (attempt - 1))
            req = urllib.request.Request(url, data=data, method="POST",
                                         headers={"Content-Type": "application/json", **headers})
            try:
                with urllib.request.urlopen(req, timeout=cfg.timeout_s) as resp:
                    raw = resp.read()
            except urllib.error.HTTPError as e:
                detail = _error_detail(e)
                if e.code == 429 or e.code >= 500:
                    last = f"HTTP {e.code}: {detail}"
                    log.warning("%s: %s (attempt %d of %d)", self.who, last, attempt + 1, cfg.max_retries + 1)
                    continue
                raise _HTTPStatus(e.code, f"{self.who}: HTTP {e.code} from {url}: {detail}") from None
            except TimeoutError:
                last = f"no reply within {cfg.timeout_s:g} s"
                log.warning("%s: %s (attempt %d of %d)", self.who, last, attempt + 1, cfg.max_retries + 1)
                continue
            except urllib.error.URLError as e:
                reason = e.reason
                last = (f"no reply within {cfg.timeout_s:g} s" if isinstance(reason, TimeoutError)
                        else f"cannot reach {self.base_url} ({reason})")
                log.warning("%s: %s (attempt %d of %d)", self.who, last, attempt + 1, cfg.max_retries + 1)
                continue
            except OSError as e:  # connection reset mid-read and the like
                last = f"connection error ({e})"
                log.warning("%s: %s (attempt %d of %d)", self.who, last, attempt + 1, cfg.max_retries + 1)
                continue
            try:
                decoded = json.loads(raw.decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError):
                raise LLMError(f"{self.who}: the server's response is not JSON: {_excerpt(raw)}") from None
            if not isinstance(decoded, dict):
                raise LLMError(f"{self.who}: the server's response is not a JSON object: {_excerpt(raw)}")
            return decoded, attempt + 1
        raise LLMError(f"{self.who}: gave up after {cfg.max_retries + 1} attempts: {last}")


class _HTTPStatus(LLMError):
    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code


def _excerpt(raw: bytes | str, n: int = 200) -> str:
    s = raw.decode("utf-8", "replace") if isinstance(raw, bytes) else raw
    s = " ".join(s.split())
    return repr(s[:n] + ("..." if len(s) > n else ""))


def _error_detail(e: urllib.error.HTTPError) -> str:
    try:
        body = e.read()
    except OSError:
        body = b""
    try:
        msg = json.loads(body).get("error", {})
        if isinstance(msg, dict) and msg.get("message"):
            return _excerpt(str(msg["message"]))
    except (json.JSONDecodeError, AttributeError, UnicodeDecodeError):
        pass
    return _excerpt(body) if body else str(e.reason)


class OpenAIClient(_HTTPClient):
    """OpenAI chat completions (or any server that speaks the protocol)."""

    name = "openai"

    def complete(self, system: str, user: str, schema: dict[str, Any] | None = None) -> LLMReply:
        key = self._key()
        body: dict[str, Any] = {
            "model": self.model,
            "messages": [{"role": "system", "content": system}, {"role": "user", "content": user}],
            "temperature": self.config.temperature,
            "max_tokens": self.config.max_output_tokens,
        }
        if schema is not None:
            body["response_format"] = {"type": "json_schema",
                                       "json_schema": {"name": "waypoints", "strict": True, "schema": schema}}
        url = f"{self.base_url}/chat/completions"
        headers = {"Authorization": f"Bearer {key}"}
        try:
            resp, attempts = self._post(url, headers, body)
        except _HTTPStatus as e:
            if schema is None or e.code != 400:
                raise
            log.warning("%s: the server refused structured output (%s); asking without the schema", self.who, e)
            body.pop("response_format")
            resp, attempts = self._post(url, headers, body)
            schema = None
        choices = resp.get("choices")
        if not isinstance(choices, list) or not choices or not isinstance(choices[0], dict):
            raise LLMError(f"{self.who}: malformed response (no choices): {_excerpt(json.dumps(resp))}")
        choice = choices[0]
        msg = choice.get("message") or {}
        if not isinstance(msg, dict):
            raise LLMError(f"{self.who}: malformed response (message is not an object)")
        if msg.get("refusal"):
            raise LLMError(f"{self.who} refused: {_excerpt(str(msg['refusal']))}")
        finish = choice.get("finish_reason")
        if finish == "content_filter":
            raise LLMError(f"{self.who}: the reply was withheld by the server's content filter")
        text = msg.get("content")
        if not isinstance(text, str) or not text.strip():
            raise LLMError(f"{self.who} returned an empty reply (finish reason {finish!r})")
        return LLMReply(text=text, model=str(resp.get("model") or self.model), finish_reason=finish,
                        structured=schema is not None, attempts=attempts)


def _gemini_schema(schema: Any) -> Any:
    """JSON schema -> Gemini's OpenAPI subset (no additionalProperties)."""
    if isinstance(schema, dict):
        return {k: _gemini_schema(v) for k, v in schema.items() if k not in ("additionalProperties", "$schema")}
    if isinstance(schema, list):
        return [_gemini_schema(v) for v in schema]
    return schema


class GeminiClient(_HTTPClient):
    """Google Gemini ``generateContent``."""

    name = "gemini"

    def complete(self, system: str, user: str, schema: dict[str, Any] | None = None) -> LLMReply:
        key = self._key()
        gen: dict[str, Any] = {"temperature": self.config.temperature, "maxOutputTokens": self.config.max_output_tokens}
        if schema is not None:
            gen["responseMimeType"] = "application/json"
            gen["responseSchema"] = _gemini_schema(schema)
        body = {
            "systemInstruction": {"parts": [{"text": system}]},
            "contents": [{"role": "user", "parts": [{"text": user}]}],
            "generationConfig": gen,
        }
        model = self.model if self.model.startswith("models/") else f"models/{self.model}"
        url = f"{self.base_url}/v1beta/{model}:generateContent"
        resp, attempts = self._post(url, {"x-goog-api-key": key}, body)
        feedback = resp.get("promptFeedback") or {}
        if isinstance(feedback, dict) and feedback.get("blockReason"):
            raise LLMError(f"{self.who} refused the prompt: blocked ({feedback['blockReason']})")
        cands = resp.get("candidates")
        if not isinstance(cands, list) or not cands or not isinstance(cands[0], dict):
            raise LLMError(f"{self.who} returned no candidates: {_excerpt(json.dumps(resp))}")
        cand = cands[0]
        finish = cand.get("finishReason")
        if finish in ("SAFETY", "RECITATION", "BLOCKLIST", "PROHIBITED_CONTENT", "SPII"):
            raise LLMError(f"{self.who} refused: finish reason {finish}")
        parts = (cand.get("content") or {}).get("parts") if isinstance(cand.get("content"), dict) else None
        texts = [p.get("text", "") for p in parts or [] if isinstance(p, dict) and isinstance(p.get("text"), str)]
        text = "".join(texts)
        if not text.strip():
            raise LLMError(f"{self.who} returned an empty reply (finish reason {finish!r})")
        return LLMReply(text=text, model=str(resp.get("modelVersion") or self.model), finish_reason=finish,
                        structured=schema is not None, attempts=attempts)


_CLIENTS: dict[str, type[_HTTPClient]] = {"openai": OpenAIClient, "gemini": GeminiClient}


def make_llm_client(config: LLMConfig) -> LLMClient | None:
    """The client of ``config.backend`` (None for ``none``); a clear error when its key is missing."""
    if config.backend == "none":
        return None
    client = _CLIENTS[config.backend](config)
    if not client.is_available():
        client._key()  # raises the error that names the variable
    return client


@dataclass
class RecordedExchange:
    """A prompt and the reply it got (written beside a plan for auditing; no key in it)."""

    backend: str
    model: str
    system: str
    user: str
    reply: str = ""
    structured: bool = False
    attempts: int = 0
    error: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)
