"""Every teacher wait has a bound: dripping bodies, silent servers, long Retry-After, 5xx forever,
task retries of a stopped day, SIGTERM in a backoff, Ctrl-C in a stalled request, and a key no
header can carry; a Retry-After that is no wait (-5, inf) gets the backoff."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from openai_stub import Drip, Error, Hang, OpenAIStub, Reply, rate_limited
from tiny import teacher_cfg

from vlmvac.deadline import pause, stopping, with_deadline, within
from vlmvac.teacher import (
    OpenAIVLM,
    SimulatedGrounder,
    TeacherError,
    TeacherServerError,
    TeacherTimeout,
    TeacherUnavailable,
    TeacherWaitTooLong,
    query_frames,
)
from vlmvac.types import Frame

ROOT = Path(__file__).resolve().parents[2]
GOOD = "nails, avoid, 2, wooden floor"


def _frames(n: int) -> list[Frame]:
    rng = np.random.default_rng(0)
    return [Frame(f"f{i}", rng.integers(0, 255, (16, 16, 3), np.uint8), 1) for i in range(n)]


def _vlm(stub: OpenAIStub, **kw) -> OpenAIVLM:
    kw.setdefault("sleep", lambda s: None)
    return OpenAIVLM(base_url=stub.base_url, api_key="sk-test", **kw)


def _timed(fn, *args, **kw) -> tuple[object, float]:
    t0 = time.monotonic()
    try:
        out = fn(*args, **kw)
    except Exception as e:  # the caller checks what was raised and when
        out = e
    return out, time.monotonic() - t0


# ---------------------------------------------------------------- one request, one frame


@pytest.mark.slow
def test_a_dripping_body_ends_at_the_total_deadline() -> None:
    # ~300 bytes at 20 ms each: 6 s for the body, far past the 0.5 s deadline of each request
    with OpenAIStub(default=Drip(GOOD, interval_s=0.02)) as stub:
        err, took = _timed(_vlm(stub, timeout_s=0.5, max_retries=3).ask, _frames(1)[0])
        asked = len(stub.requests)
    assert isinstance(err, TeacherTimeout) and "timed out after 0.5s" in str(err)
    assert asked == 2  # one retry of a timeout, then it fails
    assert 0.9 < took < 2.0  # two whole deadlines, not the body's 6 s each


def test_a_slow_drip_that_fits_the_deadline_is_a_good_reply() -> None:
    with OpenAIStub(default=Drip(GOOD, interval_s=0.001)) as stub:
        reply = _vlm(stub, timeout_s=10).ask(_frames(1)[0])
    assert reply.raw == GOOD


def test_a_server_that_never_sends_headers_fails_within_two_deadlines() -> None:
    with OpenAIStub(default=Hang(60)) as stub:
        err, took = _timed(_vlm(stub, timeout_s=0.4, max_retries=4).ask, _frames(1)[0])
        asked = len(stub.requests)
    assert isinstance(err, TeacherTimeout) and asked == 2
    assert 0.7 < took < 1.6


def test_the_deadline_wraps_any_httpx_client() -> None:
    with OpenAIStub(default=Drip(GOOD, interval_s=0.05)) as stub:
        client = with_deadline(httpx.Client(), 0.3)
        url = stub.base_url + "/chat/completions"
        err, took = _timed(client.post, url, json={"model": "m", "messages": []})
    assert isinstance(err, httpx.ReadTimeout) and "0.3s" in str(err) and took < 0.8
    with OpenAIStub(default=Reply(GOOD)) as stub:
        client = with_deadline(httpx.Client(), 5)
        r = client.post(stub.base_url + "/chat/completions", json={"messages": []})
    assert r.status_code == 200 and r.json()["choices"][0]["message"]["content"] == GOOD
    with pytest.raises(ValueError, match="finite"):
        with_deadline(httpx.Client(), float("inf"))


def test_within_bounds_a_whole_block_of_requests() -> None:
    with OpenAIStub(default=Hang(60)) as stub:
        client = with_deadline(httpx.Client(), 30)
        with within(0.3):
            err, took = _timed(client.post, stub.base_url + "/chat/completions", json={})
    assert isinstance(err, httpx.ReadTimeout) and took < 0.8


def test_a_retry_after_past_the_bound_fails_at_once() -> None:
    sleeps: list[float] = []
    with OpenAIStub(default=rate_limited(3600)) as stub:
        err, took = _timed(_vlm(stub, sleep=sleeps.append).ask, _frames(1)[0])
        asked = len(stub.requests)
    assert isinstance(err, TeacherWaitTooLong) and asked == 1 and sleeps == [] and took < 2
    assert "wait 3600s (Retry-After), past the 45s bound on one frame" in str(err)


@pytest.mark.slow
def test_500_forever_ends_within_the_frame_bound() -> None:
    # backoff 1, 2, 4, 8 s: the 8 s wait would pass the 2 x 1 + 5 = 7 s bound, so it is not made
    sleeps: list[float] = []
    with OpenAIStub(default=Error(500, "upstream exploded")) as stub:
        err, _ = _timed(_vlm(stub, timeout_s=1, sleep=sleeps.append).ask, _frames(1)[0])
        asked = len(stub.requests)
    assert isinstance(err, TeacherServerError) and "would pass the 7s bound" in str(err)
    assert sleeps == [1.0, 2.0, 4.0] and asked == 4  # injected sleeps take no time
    with OpenAIStub(default=Error(500)) as stub:  # real waits: 1 + 2 s, then 4 s would pass 5.4
        err, took = _timed(_vlm(stub, timeout_s=0.2, sleep=pause).ask, _frames(1)[0])
        asked = len(stub.requests)
    assert isinstance(err, TeacherServerError) and asked == 3 and 2.9 < took < 5.4


# ---------------------------------------------------------------- a day's teacher step


def test_a_retry_after_past_the_bound_stops_the_whole_batch_at_once() -> None:
    with OpenAIStub(default=rate_limited(3600)) as stub:
        res, took = _timed(
            query_frames, _frames(8), _vlm(stub), SimulatedGrounder(), concurrency=4, breaker=5
        )
        asked = len(stub.requests)
    assert asked <= 4 and took < 3
    assert all(r.status == "failed" for r in res)
    assert any("TeacherWaitTooLong" in r.error_text for r in res)
    assert all("not asked: the day stopped asking" in r.error_text for r in res[4:])


@pytest.mark.slow
def test_500_forever_trips_the_breaker_and_waits_stop_when_it_opens() -> None:
    with OpenAIStub(default=Error(500)) as stub:
        vlm = _vlm(stub, timeout_s=1, backoff_s=0.01, sleep=pause)
        res, took = _timed(
            query_frames, _frames(20), vlm, SimulatedGrounder(), concurrency=1, breaker=5
        )
        asked = len(stub.requests)
    assert asked == 5 * 5  # five frames of five tries each, then the breaker opens
    assert all("circuit breaker opened after 5" in r.error_text for r in res[5:])
    assert took < 5


def test_429_forever_counts_towards_the_breaker() -> None:
    with OpenAIStub(default=rate_limited()) as stub:
        vlm = _vlm(stub, max_retries=1)
        res = query_frames(_frames(10), vlm, SimulatedGrounder(), concurrency=1, breaker=3)
        asked = len(stub.requests)
    assert asked == 3 * 2 and all("circuit breaker opened after 3" in r.error_text for r in res[3:])


def test_a_breaker_ends_the_backoff_waits_of_requests_in_flight() -> None:
    # the first request is refused (an endpoint failure); the others sit in a 30 s backoff on 503s
    with OpenAIStub(lambda i, body: Error(401) if i == 0 else Error(503)) as stub:
        vlm = _vlm(stub, backoff_s=30, max_backoff_s=30, sleep=pause)
        res, took = _timed(
            query_frames, _frames(3), vlm, SimulatedGrounder(), concurrency=3, breaker=1
        )
    assert took < 3
    kinds = sorted(r.error_text.split(":")[0] for r in res)
    assert kinds == ["TeacherRefused", "TeacherStopped", "TeacherStopped"]


def test_pause_returns_early_once_stopped() -> None:
    import threading

    ev = threading.Event()
    threading.Timer(0.2, ev.set).start()
    with stopping(ev):
        slept, took = _timed(pause, 30)
    assert slept is False and took < 1


def test_a_day_told_to_wait_an_hour_fails_at_once_saying_so(tmp_path: Path) -> None:
    from vlmvac.pipeline.day import Day

    with OpenAIStub(default=rate_limited(3600)) as stub:
        cfg = teacher_cfg(tmp_path, stub.base_url, teacher_concurrency=2)
        t0 = time.monotonic()
        with pytest.raises(TeacherUnavailable, match="asked to wait past the bound") as e:
            Day.run(cfg, 1)
        assert len(stub.requests) <= 2
    assert "Retry-After" in str(e.value) and "3600" in str(e.value) and not e.value.transient
    assert time.monotonic() - t0 < 60  # the day's frames and student, not an hour


@pytest.mark.slow
def test_the_task_retry_never_restarts_a_stopped_day(tmp_path: Path) -> None:
    from prefect.states import Failed

    from flows.day import _transient
    from vlmvac.pipeline.day import Day

    for action in (Error(500), Hang(60)):
        with OpenAIStub(default=action) as stub:
            cfg = teacher_cfg(tmp_path, stub.base_url, teacher_timeout_s=0.2)
            with pytest.raises(TeacherUnavailable) as e:
                Day.run(cfg, 1)
        assert not e.value.transient and not _transient(None, None, Failed(data=e.value))


@pytest.mark.slow
def test_the_query_teacher_task_is_not_retried_after_the_breaker(
    tmp_path: Path, prefect_harness
) -> None:
    from flows.day import day_flow

    with OpenAIStub(default=Error(500)) as stub:
        cfg = teacher_cfg(
            tmp_path,
            stub.base_url,
            teacher_breaker=2,
            teacher_concurrency=1,
            teacher_timeout_s=0.2,  # a frame's bound 5.4 s: tries after 0, 1 and 3 s
        )
        with pytest.raises(TeacherUnavailable, match="circuit breaker"):
            day_flow(cfg.to_dict(), 1)
        asked = len(stub.requests)
    assert asked == 2 * 3  # two frames of three tries, once: no task retry asked them again


# ---------------------------------------------------------------- local problems, said so


def test_a_non_ascii_key_is_a_local_problem_in_one_line(monkeypatch) -> None:
    key = "sk-t\u00e9st\u201cabc"
    with OpenAIStub(default=Reply(GOOD)) as stub:
        with pytest.raises(TeacherError) as e:
            OpenAIVLM(base_url=stub.base_url, api_key=key)
        assert stub.requests == []
    msg = str(e.value)
    assert "non-ASCII" in msg and "\n" not in msg and "t\u00e9st" not in msg and key not in msg
    from vlmvac.embed import OpenAIEmbedder

    monkeypatch.setenv("OPENAI_API_KEY", key)
    with pytest.raises(RuntimeError, match="non-ASCII") as e:
        OpenAIEmbedder(base_url="http://127.0.0.1:9/v1")
    assert key not in str(e.value)


def test_a_timeout_that_is_not_finite_is_refused_before_any_request() -> None:
    for bad in (float("inf"), float("nan"), 0, -5):
        with pytest.raises(TeacherError, match="finite number of seconds above 0"):
            OpenAIVLM(base_url="http://127.0.0.1:9/v1", api_key="sk-test", timeout_s=bad)


# ---------------------------------------------------------------- SIGTERM


@pytest.mark.slow
def test_sigterm_stops_a_backfill_in_a_backoff_within_5_s(
    tmp_path: Path, fresh_prefect_home: Path
) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("PREFECT_API_URL", "OPENAI_API_KEY")}
    env["PREFECT_HOME"] = str(fresh_prefect_home)
    with OpenAIStub(default=rate_limited()) as stub:
        argv = ["backfill", "--days", "1", "--frames-per-day", "8", "--epochs", "1"]
        argv += ["--embedder", "tfidf", "--base", "scratch", "--workers", "1", "--methods"]
        argv += ["naive", "--teacher", "openai", "--grounder", "simulated"]
        argv += ["--teacher-base-url", stub.base_url, "--storage", str(tmp_path / "store")]
        proc = subprocess.Popen(
            [sys.executable, "-m", "flows.cli", *argv],
            cwd=ROOT,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            t0 = time.monotonic()
            while not stub.requests and proc.poll() is None and time.monotonic() - t0 < 240:
                time.sleep(0.05)
            assert stub.requests, f"no teacher request: {proc.poll()}"
            time.sleep(1.5)  # every worker is now in a backoff wait (1 s, then 2 s, ...)
            sent = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=30)
            took = time.monotonic() - sent
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert proc.returncode != 0 and took < 5, (took, proc.stderr.read()[-500:])


# The CLI as a user's terminal starts it: Ctrl-C raising KeyboardInterrupt. A test run in the
# background inherits SIGINT ignored; it is set in the child itself, since a preexec_fn would run
# Python in a fork of this process, where Prefect's at-fork handler crashes once it has threads.
_WITH_CTRL_C = (
    "import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
    "sys.argv[0] = 'flows.cli'; runpy.run_module('flows.cli', run_name='__main__', alter_sys=True)"
)


@pytest.mark.slow
@pytest.mark.parametrize("times", [1, 2])
def test_ctrl_c_stops_a_backfill_in_a_stalled_request_within_5_s(
    tmp_path: Path, fresh_prefect_home: Path, times: int
) -> None:
    from vlmvac.pool import Pool

    env = {k: v for k, v in os.environ.items() if k not in ("PREFECT_API_URL", "OPENAI_API_KEY")}
    env["PREFECT_HOME"] = str(fresh_prefect_home)
    store = tmp_path / "store"
    with OpenAIStub(default=Hang(120)) as stub:  # accepts, never answers
        argv = ["backfill", "--days", "1", "--frames-per-day", "8", "--epochs", "1"]
        argv += ["--embedder", "tfidf", "--base", "scratch", "--workers", "1", "--methods"]
        argv += ["naive", "--teacher", "openai", "--grounder", "simulated"]
        argv += ["--teacher-base-url", stub.base_url, "--storage", str(store)]
        proc = subprocess.Popen(
            [sys.executable, "-c", _WITH_CTRL_C, *argv],
            cwd=ROOT,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            t0 = time.monotonic()
            while not stub.requests and proc.poll() is None and time.monotonic() - t0 < 240:
                time.sleep(0.05)
            assert stub.requests, f"no teacher request: {proc.poll()}"
            time.sleep(1.0)
            sent = time.monotonic()
            for _ in range(times):
                proc.send_signal(signal.SIGINT)
                time.sleep(0.2)
            proc.wait(timeout=60)
            took = time.monotonic() - sent
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert proc.returncode != 0 and took < 5, (took, proc.stderr.read()[-500:])
    assert Pool(store).read("daily_metrics").num_rows == 0  # the day is not recorded done


@pytest.mark.parametrize("value", ["-5", "-0", "+5", "inf", "-inf", "nan", "1e400", "9" * 400])
def test_a_retry_after_that_is_no_wait_gets_the_backoff(value: str) -> None:
    from openai_stub import Error

    from vlmvac.teacher.openai_vlm import retry_after_s

    assert retry_after_s({"retry-after": value}) is None
    assert retry_after_s({"retry-after-ms": value, "retry-after": "2"}) == 2.0
    sleeps: list[float] = []
    limited = Error(429, "Rate limit reached for requests", {"Retry-After": value})
    with OpenAIStub([limited, limited], default=Reply(GOOD)) as stub:
        assert _vlm(stub, sleep=sleeps.append).ask(_frames(1)[0]).raw == GOOD
        assert len(stub.requests) == 3
    assert sleeps == [1.0, 2.0]  # the backoff, not an immediate retry


@pytest.mark.slow
def test_a_retry_after_that_fits_the_bound_but_not_what_is_left_fails_only_the_frame() -> None:
    from vlmvac.teacher import TeacherRateLimited

    # bound 2 x 1 + 5 = 7 s; real waits of 1 + 2 s leave 4 s, then Retry-After asks 6 s
    sleeps: list[float] = []
    script = [Error(500), Error(500), rate_limited(6), Reply(GOOD)]
    with OpenAIStub(script) as stub:
        vlm = _vlm(stub, timeout_s=1, sleep=lambda s: (sleeps.append(s), time.sleep(s)))
        err, _ = _timed(vlm.ask, _frames(1)[0])
    assert isinstance(err, TeacherRateLimited) and not isinstance(err, TeacherWaitTooLong)
    assert "another try would pass the 7s bound" in str(err) and sleeps == [1.0, 2.0]


def test_the_openai_embedder_has_the_total_deadline_too() -> None:
    import socket
    import threading

    from vlmvac.embed import EmbedderError, OpenAIEmbedder

    srv = socket.create_server(("127.0.0.1", 0))
    done = threading.Event()

    def drip() -> None:  # headers at once, then a 2000-byte body one byte each 20 ms (40 s)
        conn, _ = srv.accept()
        with conn:
            conn.recv(65536)
            conn.sendall(b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\n")
            conn.sendall(b"Content-Length: 2000\r\n\r\n")
            while not done.wait(0.02):
                try:
                    conn.sendall(b" ")
                except OSError:
                    return

    threading.Thread(target=drip, daemon=True).start()
    try:
        url = f"http://127.0.0.1:{srv.getsockname()[1]}/v1"
        emb = OpenAIEmbedder(base_url=url, api_key="sk-test", max_retries=0, timeout_s=0.5)
        err, took = _timed(emb.embed, ["crumbs"])
    finally:
        done.set()
        srv.close()
    assert isinstance(err, EmbedderError) and "timed out" in str(err) and took < 1.5
