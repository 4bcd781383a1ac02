"""The paper's teacher: GPT-4o (or any OpenAI-compatible VLM endpoint) via the official SDK."""

from __future__ import annotations

import base64
import copy
import email.utils
import logging
import math
import os
import re
import time
from collections.abc import Callable

import cv2
import numpy as np

from vlmvac.deadline import (
    ascii_key,
    check_seconds,
    openai_http_client,
    pause,
    remaining,
    stopped,
    within,
)
from vlmvac.teacher.base import (
    TeacherBadReply,
    TeacherBadRequest,
    TeacherError,
    TeacherFailed,
    TeacherRateLimited,
    TeacherRefused,
    TeacherReply,
    TeacherServerError,
    TeacherStopped,
    TeacherTimeout,
    TeacherUnreachable,
    TeacherWaitTooLong,
)
from vlmvac.teacher.prompt import PROMPT_VERSION, render_prompt
from vlmvac.types import Frame

log = logging.getLogger(__name__)

REDACTED = "[REDACTED]"
# Not inside a word: "desk-drawer" is an answer, not a key.
_KEY_LIKE = re.compile(r"(?<![A-Za-z0-9])sk-[A-Za-z0-9_\-*.]{6,}")
_DELAY = re.compile(r"\d+(\.\d+)?", re.ASCII)
_RETRY_STATUSES = {408, 409, 429}
_REFUSED_STATUSES = {401, 403, 404}
_BAD_REQUEST_STATUSES = {400, 413, 415, 422}


def png_data_url(image: np.ndarray) -> str:
    """An RGB uint8 image as a base64 PNG data URL."""
    arr = np.ascontiguousarray(image)
    if arr.ndim == 3 and arr.shape[2] == 3:
        arr = cv2.cvtColor(arr, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", arr)
    if not ok:
        raise ValueError(f"could not PNG-encode an image of shape {image.shape}")
    return "data:image/png;base64," + base64.b64encode(buf.tobytes()).decode("ascii")


def _delay(value: str, unit_s: float) -> float | None:
    """A header's count of `unit_s` as seconds; None unless digits (a fraction allowed) that
    give a finite number: no sign, exponent, `inf`, `nan` or `1_000`, as Python's float takes."""
    if not _DELAY.fullmatch(value.strip()):
        return None
    seconds = float(value) * unit_s
    return seconds if math.isfinite(seconds) else None


def retry_after_s(headers: object) -> float | None:
    """Seconds a response asks us to wait (`retry-after-ms`, `retry-after` seconds or HTTP date).

    None (so the backoff applies) when absent or not a wait: a negative or non-finite number
    (`-5`, `1e400`, `inf`, `nan`), a signed one, text. A date already past gives 0.
    """
    get = getattr(headers, "get", None)
    if get is None:
        return None
    ms = get("retry-after-ms")
    if ms is not None and (wait := _delay(str(ms), 0.001)) is not None:
        return wait
    value = get("retry-after")
    if value is None:
        return None
    if (wait := _delay(str(value), 1.0)) is not None:
        return wait
    try:  # not a wait in seconds (-5, 1e400, inf): a date, or nothing
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    return max(when.timestamp() - time.time(), 0.0)


def redact(text: str, secret: str | None = None) -> str:
    """`text` with `secret` (an API key) and anything that looks like an OpenAI key masked.

    The one rule for every text an endpoint sends back: error bodies and answers alike.
    """
    if secret and secret != "EMPTY":
        text = text.replace(secret, REDACTED)
    return _KEY_LIKE.sub(REDACTED, text)


class OpenAIVLM:
    """Asks an OpenAI-compatible chat endpoint the paper's prompt about one frame, with retries.

    Every request has a total deadline of `timeout_s` (connect plus every byte, see
    `vlmvac.deadline`), and one frame's requests and waits together end within `max_ask_s`
    (default 2 x timeout_s + 5: two whole tries and the backoff between them). Retries
    (exponential backoff capped at `max_backoff_s`, `Retry-After` honoured) on 429, 408/409, 5xx
    and connection errors; a timeout is retried `max_transport_retries` times; a wait that would
    pass `max_ask_s` is not made: the frame fails at once, and a `Retry-After` longer than
    `max_ask_s` raises `TeacherWaitTooLong`, which stops the day. 401/403/404, 400 and other errors fail at once,
    each as its own `TeacherError` so the day can tell a dead endpoint from one bad frame. The
    SDK's own retries are off (this loop bounds them); `sleep` is injectable and by default
    returns early when the day stops (`vlmvac.deadline.pause`). The API key is never shown in
    reprs, logs or exceptions, nor kept in a reply (masked by `redact`, as error bodies are).
    """

    name = "openai"
    default_grounder = "vlm"  # the same model boxes the items it names
    needs_key = True  # OPENAI_API_KEY unless a base URL points at a local server

    def __init__(
        self,
        model: str = "gpt-4o",
        base_url: str | None = None,
        api_key: str | None = None,
        timeout_s: float = 20.0,
        max_retries: int = 4,
        backoff_s: float = 1.0,
        max_backoff_s: float = 30.0,
        max_transport_retries: int = 1,
        max_ask_s: float | None = None,
        sleep: Callable[[float], object] = pause,
        max_tokens: int = 60,
        image_detail: str = "auto",
        prompt_version: str = PROMPT_VERSION,
    ):
        import openai  # the SDK is only needed by this teacher

        key = api_key or os.environ.get("OPENAI_API_KEY", "")
        if not key:
            if base_url is None:
                raise TeacherError("no OpenAI API key: set OPENAI_API_KEY or pass api_key")
            key = "EMPTY"  # local OpenAI-compatible servers (vLLM, Ollama) ignore the key
        try:
            ascii_key(key)
            self.timeout_s = check_seconds(timeout_s, "the teacher's timeout_s")
            ask_s = 2 * self.timeout_s + 5 if max_ask_s is None else max_ask_s
            self.max_ask_s = check_seconds(ask_s, "the teacher's max_ask_s")
        except ValueError as e:  # a local problem: said as such, never as the server's reply
            raise TeacherError(str(e)) from None
        self._secret = key
        self.model = model
        self.base_url = base_url
        self.max_retries = int(max_retries)
        self.backoff_s = float(backoff_s)
        self.max_backoff_s = float(max_backoff_s)
        self.max_transport_retries = int(max_transport_retries)
        self.sleep = sleep
        self.max_tokens = max_tokens
        self.image_detail = image_detail
        self.prompt_version = prompt_version
        self.prompt = render_prompt(prompt_version)
        self._openai = openai
        self._client = openai.OpenAI(
            api_key=key,
            base_url=base_url,
            timeout=self.timeout_s,
            max_retries=0,
            http_client=openai_http_client(self.timeout_s),
        )

    def __repr__(self) -> str:
        return (
            f"OpenAIVLM(model={self.model!r}, base_url={self.base_url!r}, api_key={REDACTED!r}, "
            f"timeout_s={self.timeout_s}, max_retries={self.max_retries}, max_ask_s={self.max_ask_s})"
        )

    def redact(self, text: str) -> str:
        """`text` with the API key (and anything that looks like an OpenAI key) masked."""
        return redact(text, self._secret)

    def ask(self, frame: Frame) -> TeacherReply:
        """Ask about one frame; TeacherTimeout/RateLimited/Failed once the retries run out."""
        with within(self.max_ask_s):
            return self._ask(frame)

    def _ask(self, frame: Frame) -> TeacherReply:
        image = {"url": png_data_url(frame.image), "detail": self.image_detail}
        content = [{"type": "text", "text": self.prompt}, {"type": "image_url", "image_url": image}]
        messages = [{"role": "user", "content": content}]
        t0 = time.perf_counter()
        attempts = self.max_retries + 1
        transport = 0
        for attempt in range(attempts):
            try:
                resp = self._client.chat.completions.create(
                    model=self.model, messages=messages, temperature=0, max_tokens=self.max_tokens
                )
                return self._reply(resp, time.perf_counter() - t0, frame)
            except self._openai.OpenAIError as e:
                kind, wait, message = self._classify(e)
            except ValueError as e:  # a 200 whose JSON body does not parse
                kind, wait, message = "bad_reply", None, f"not a chat completion: {e}"
            transport += kind in ("timeout", "unreachable")
            # Raised outside the except block so the SDK error (which may quote the key) is not
            # even kept as __context__.
            tries = f"after {attempt + 1} attempt{'s' if attempt else ''}"
            last = attempt == attempts - 1 or transport > self.max_transport_retries
            if wait is None or last:
                raise _ERRORS[kind](
                    f"{self.model} on frame {frame.frame_id!r}: {message} ({tries})"
                )
            asked = wait >= 0
            delay = wait if asked else min(self._backoff(attempt), self.max_backoff_s)
            left = remaining() or 0.0
            if delay >= left:
                bound = f"the {self.max_ask_s:g}s bound on one frame"
                if asked and delay >= self.max_ask_s:  # no frame could wait that long
                    raise TeacherWaitTooLong(
                        f"{self.model} on frame {frame.frame_id!r}: {message}; the endpoint asks "
                        f"to wait {delay:g}s (Retry-After), past {bound} ({tries})"
                    )
                raise _ERRORS[kind](
                    f"{self.model} on frame {frame.frame_id!r}: {message} ({tries}; another try "
                    f"would pass {bound})"
                )
            n = self.max_retries
            log.warning("%s: %s; retry %d/%d in %.2fs", self.model, message, attempt + 1, n, delay)
            self.sleep(delay)
            if stopped():
                raise TeacherStopped(
                    f"{self.model} on frame {frame.frame_id!r}: {message}; not retried, the day "
                    f"stopped asking ({tries})"
                )
        raise AssertionError("unreachable")

    def asking(self, prompt: str, prompt_version: str, max_tokens: int) -> OpenAIVLM:
        """This client asking `prompt` instead (same endpoint, model, key, timeout and retries)."""
        other = copy.copy(self)  # shares the SDK client and its connections
        other.prompt, other.prompt_version, other.max_tokens = prompt, prompt_version, max_tokens
        return other

    def _backoff(self, attempt: int) -> float:
        return self.backoff_s * (2.0**attempt)

    def _classify(self, e: Exception) -> tuple[str, float | None, str]:
        """(kind, wait, message); wait: None = don't retry, -1 = backoff, else seconds."""
        oa = self._openai
        if isinstance(e, oa.APITimeoutError):
            return "timeout", -1.0, f"timed out after {self.timeout_s:g}s (deadline on the request)"
        if isinstance(e, oa.APIConnectionError):
            return "unreachable", -1.0, f"connection error: {self.redact(str(e))}"
        if isinstance(e, oa.APIStatusError):
            status = e.status_code
            text = f"HTTP {status}: {self.redact(str(getattr(e, 'message', e)))}"
            if status in _RETRY_STATUSES or status >= 500:
                after = retry_after_s(e.response.headers)
                kind = "rate_limited" if status == 429 else "server"
                return kind, (-1.0 if after is None else after), text
            if status in _REFUSED_STATUSES:
                return "refused", None, text
            if status in _BAD_REQUEST_STATUSES:
                return "bad_request", None, text
            return "failed", None, text
        if isinstance(e, oa.APIResponseValidationError):
            return "bad_reply", None, f"not a chat completion: {self.redact(str(e))[:200]}"
        return "failed", None, f"{type(e).__name__}: {self.redact(str(e))}"

    def _reply(self, resp: object, latency_s: float, frame: Frame) -> TeacherReply:
        choices = getattr(resp, "choices", None) or []
        message = getattr(choices[0], "message", None) if choices else None
        content = getattr(message, "content", None)
        if not isinstance(content, str):
            # An empty or HTML 200 is transport garbage, not the model's answer: never cached.
            got = type(resp).__name__ if not isinstance(resp, str) else repr(resp[:80])
            raise TeacherBadReply(
                f"{self.model} on frame {frame.frame_id!r}: the endpoint answered 200 without a "
                f"chat completion message (got {self.redact(got)})"
            )
        usage = getattr(resp, "usage", None)
        # An endpoint may echo the request's Authorization header: what it says is stored and
        # cached, so it is masked like an error body.
        return TeacherReply(
            raw=self.redact(content.strip()),
            latency_s=latency_s,
            prompt_tokens=int(getattr(usage, "prompt_tokens", 0) or 0),
            completion_tokens=int(getattr(usage, "completion_tokens", 0) or 0),
            model=self.redact(str(getattr(resp, "model", None) or self.model)),
            prompt_version=self.prompt_version,
        )


_ERRORS: dict[str, type[TeacherError]] = {
    "timeout": TeacherTimeout,
    "rate_limited": TeacherRateLimited,
    "failed": TeacherFailed,
    "unreachable": TeacherUnreachable,
    "server": TeacherServerError,
    "refused": TeacherRefused,
    "bad_request": TeacherBadRequest,
    "bad_reply": TeacherBadReply,
}
