"""A loopback OpenAI-compatible server for tests and benchmarks: scripted replies, recorded requests.

    with OpenAIStub([rate_limited(2), Reply("nails, avoid, 2, wooden floor")]) as stub:
        vlm = OpenAIVLM(base_url=stub.base_url, api_key="sk-test")
        ...
        assert len(stub.requests) == 2

The script gives the action for each request in order (then `default`), or is a callable
`(index, body) -> action`. Actions: `Reply` (a chat completion), `Error` (a status with an OpenAI
error body and headers), `Hang` (answer nothing for a while, then drop the connection), `Raw` (a 200 of garbage),
`Drip` (a good 200 whose body comes a byte at a time).

Grounding requests (the `vlm` grounder's, whose prompt asks for `"boxes"`) are answered from
`ground` instead, scripted the same way with its own count (default: no box); `ground_requests`
lists them. `request_image(body)` decodes the image a request sent, for callables that answer
by picture. Embedding requests get vectors (`stub_vector`), or the i-th gets `embed[i]` (a `Raw`
or an `Error`); `embed_requests` counts them.
"""

from __future__ import annotations

import base64
import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer


@dataclass
class Reply:
    """A well-formed chat completion whose message is `text`; `{api_key}` in the text or the
    model echoes the bearer key."""

    text: str
    prompt_tokens: int = 120
    completion_tokens: int = 9
    model: str = "gpt-4o-stub"


@dataclass
class Error:
    """An HTTP error with an OpenAI-style body; `{api_key}` in the message echoes the bearer key."""

    status: int
    message: str = "stub error"
    headers: dict[str, str] = field(default_factory=dict)


@dataclass
class Hang:
    """Send nothing for `seconds` (cut short when the stub stops), then close the connection."""

    seconds: float = 5.0


@dataclass
class Raw:
    """A 200 whose body is `body` as is (transport garbage: empty, HTML, not JSON)."""

    body: bytes = b""
    content_type: str = "text/html"


@dataclass
class Drip:
    """A 200 chat completion of `text`: headers at once, then the body `interval_s` per byte."""

    text: str = "crumbs, suck, 1, gray carpet"
    interval_s: float = 1.0


Action = Reply | Error | Hang | Raw | Drip


def rate_limited(retry_after: float | None = None) -> Error:
    """A 429, with a Retry-After header (seconds) when given."""
    headers = {} if retry_after is None else {"Retry-After": f"{retry_after:g}"}
    return Error(429, "Rate limit reached for requests", headers)


@dataclass
class Recorded:
    """One request the stub received."""

    path: str
    headers: dict[str, str]
    body: dict
    t: float


class OpenAIStub:
    """`POST /v1/chat/completions` on 127.0.0.1 (a free port), as a context manager."""

    def __init__(
        self,
        script: list[Action] | Callable[[int, dict], Action] | None = None,
        default: Action | None = None,
        latency_s: float = 0.0,
        ground: list[Action] | Callable[[int, dict], Action] | None = None,
        ground_default: Action | None = None,
        embed: list[Action] | None = None,
    ):
        self.script = script if script is not None else []
        self.default = default or Reply("crumbs, suck, 1, gray carpet")
        self.ground = ground if ground is not None else []
        self.ground_default = ground_default or Reply('{"boxes": []}')
        self.ground_requests: list[Recorded] = []
        self.embed = embed if embed is not None else []
        self.embed_requests = 0
        self.latency_s = latency_s
        self.requests: list[Recorded] = []
        self.in_flight = 0
        self.max_in_flight = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._server: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None

    @property
    def base_url(self) -> str:
        """The `base_url` to give an OpenAI client."""
        assert self._server is not None, "the stub is not running"
        return f"http://127.0.0.1:{self._server.server_address[1]}/v1"

    def __enter__(self) -> OpenAIStub:
        stub = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *args: object) -> None:  # keep test output quiet
                pass

            def do_POST(self) -> None:
                stub._handle(self)

        self._server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._server.daemon_threads = True
        self._thread = threading.Thread(
            target=self._server.serve_forever, args=(0.05,), daemon=True
        )
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def _action(self, index: int, body: dict, ground: bool) -> Action:
        script, default = (
            (self.ground, self.ground_default) if ground else (self.script, self.default)
        )
        if callable(script):
            return script(index, body)
        return script[index] if index < len(script) else default

    def _handle(self, h: BaseHTTPRequestHandler) -> None:
        length = int(h.headers.get("Content-Length") or 0)
        raw = h.rfile.read(length) if length else b""
        try:
            body = json.loads(raw or b"{}")
        except ValueError:
            body = {}
        ground = is_ground_request(body)
        with self._lock:
            # each kind of request counts its own index: a script is about one kind
            index = (
                len(self.ground_requests)
                if ground
                else len(self.requests) - len(self.ground_requests)
            )
            rec = Recorded(h.path, dict(h.headers.items()), body, time.time())
            self.requests.append(rec)
            if ground:
                self.ground_requests.append(rec)
            self.in_flight += 1
            self.max_in_flight = max(self.max_in_flight, self.in_flight)
        try:
            if h.path.rstrip("/") == "/v1/embeddings":
                with self._lock:
                    k, self.embed_requests = self.embed_requests, self.embed_requests + 1
                if k >= len(self.embed):
                    self._send(h, 200, _embeddings(body))
                    return
                action = self.embed[k]
            elif h.path.rstrip("/") != "/v1/chat/completions":
                self._send(h, 404, {"error": {"message": f"no route {h.path}"}})
                return
            else:
                action = self._action(index, body, ground)
            if self.latency_s:
                self._stop.wait(self.latency_s)
            if isinstance(action, Hang):
                self._stop.wait(action.seconds)
                h.close_connection = True
                return
            if isinstance(action, Drip):
                self._drip(h, action, body, index)
                return
            if isinstance(action, Raw):
                h.send_response(200)
                h.send_header("Content-Type", action.content_type)
                h.send_header("Content-Length", str(len(action.body)))
                h.end_headers()
                h.wfile.write(action.body)
                return
            key = h.headers.get("Authorization", "").removeprefix("Bearer ")
            if isinstance(action, Error):
                err = {"message": action.message.replace("{api_key}", key), "type": "stub_error"}
                self._send(h, action.status, {"error": err}, action.headers)
                return
            echo = Reply(
                action.text.replace("{api_key}", key),
                action.prompt_tokens,
                action.completion_tokens,
                action.model.replace("{api_key}", key),
            )
            self._send(h, 200, _completion(echo, body, index))
        except (BrokenPipeError, ConnectionResetError):
            pass  # the client gave up (e.g. its timeout fired): nothing to answer
        finally:
            with self._lock:
                self.in_flight -= 1

    def _drip(self, h: BaseHTTPRequestHandler, drip: Drip, body: dict, index: int) -> None:
        data = json.dumps(_completion(Reply(drip.text), body, index)).encode()
        h.send_response(200)
        h.send_header("Content-Type", "application/json")
        h.send_header("Content-Length", str(len(data)))
        h.end_headers()
        h.wfile.flush()
        for i in range(len(data)):
            if self._stop.wait(drip.interval_s):
                break
            h.wfile.write(data[i : i + 1])
            h.wfile.flush()
        h.close_connection = True

    @staticmethod
    def _send(h: BaseHTTPRequestHandler, status: int, payload: dict, headers=None) -> None:
        data = json.dumps(payload).encode()
        h.send_response(status)
        h.send_header("Content-Type", "application/json")
        h.send_header("Content-Length", str(len(data)))
        for k, v in (headers or {}).items():
            h.send_header(k, v)
        h.end_headers()
        h.wfile.write(data)


def request_text(body: dict) -> str:
    """The text parts of a chat request's messages."""
    parts = [
        c.get("text", "")
        for m in body.get("messages") or []
        for c in (m.get("content") if isinstance(m.get("content"), list) else [m])
        if isinstance(c, dict)
    ]
    return "\n".join(p for p in parts if isinstance(p, str))


def is_ground_request(body: dict) -> bool:
    """Whether a chat request is the `vlm` grounder's (its prompt asks for JSON "boxes")."""
    return '"boxes"' in request_text(body)


def request_image(body: dict):
    """The RGB image (numpy uint8) a chat request sent as a data URL, or None."""
    import cv2
    import numpy as np

    for m in body.get("messages") or []:
        for c in m.get("content") if isinstance(m.get("content"), list) else []:
            url = (c.get("image_url") or {}).get("url", "") if isinstance(c, dict) else ""
            if url.startswith("data:"):
                data = np.frombuffer(base64.b64decode(url.split(",", 1)[1]), np.uint8)
                return cv2.cvtColor(cv2.imdecode(data, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    return None


def _completion(reply: Reply, body: dict, index: int) -> dict:
    return {
        "id": f"chatcmpl-stub-{index}",
        "object": "chat.completion",
        "created": int(time.time()),
        "model": reply.model,
        "choices": [
            {
                "index": 0,
                "message": {"role": "assistant", "content": reply.text},
                "finish_reason": "stop",
            }
        ],
        "usage": {
            "prompt_tokens": reply.prompt_tokens,
            "completion_tokens": reply.completion_tokens,
            "total_tokens": reply.prompt_tokens + reply.completion_tokens,
        },
    }


def stub_vector(text: str, dim: int = 8) -> list[float]:
    """The stub's deterministic embedding of a text (a hash, not a meaning)."""
    import hashlib

    digest = hashlib.sha256(text.encode()).digest()
    return [b / 255.0 for b in digest[:dim]]


def _embeddings(body: dict) -> dict:
    texts = body.get("input") or []
    texts = [texts] if isinstance(texts, str) else texts
    return {
        "object": "list",
        "model": body.get("model", ""),
        "data": [
            {"object": "embedding", "index": i, "embedding": stub_vector(t)}
            for i, t in enumerate(texts)
        ],
        "usage": {"prompt_tokens": 3 * len(texts), "total_tokens": 3 * len(texts)},
    }
