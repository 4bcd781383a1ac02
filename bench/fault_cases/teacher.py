"""The teacher's faults: the circuit breaker, failed days, the reply cache, huge replies; and
the deadlines on every teacher wait.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from fault_cases.common import (
    GOOD,
    TINY,
    Cases,
    Outcome,
    cfg,
    cli,
    dead_url,
    expect,
    frames,
)
from openai_stub import Drip, Error, Hang, OpenAIStub, Raw, Reply, rate_limited

from vlmvac.pool import Pool

# ---------------------------------------------------------------- the teacher


def teacher_breaker(action, url: str | None = None, **kw) -> Callable[[Path], None]:
    def case(tmp: Path) -> None:
        from vlmvac.teacher import OpenAIVLM, SimulatedGrounder, query_frames

        with OpenAIStub(default=action) as stub:
            vlm = OpenAIVLM(
                base_url=url or stub.base_url, api_key="sk-x", sleep=lambda s: None, **kw
            )
            res = query_frames(frames(8), vlm, SimulatedGrounder(), concurrency=1, breaker=3)
        expect(all(r.status == "failed" for r in res), "a failure recorded as an answer")
        expect(all("circuit breaker" in r.error_text for r in res[3:]), "the breaker never opened")

    return case


def teacher_day(action, want: str) -> Callable[[Path], None]:
    """A day against a broken endpoint: the CLI exits 1 and nothing is written."""

    def case(tmp: Path) -> None:
        with OpenAIStub(default=action) as stub:
            argv = ["day", "--day", "1", "--teacher", "openai", "--teacher-base-url"]
            argv += [stub.base_url, "--gate-threshold", "1", "--audit-fraction", "0"]
            argv += ["--teacher-timeout-s", "0.3", "--storage", str(tmp / "store")]
            argv += [f"--{k.replace('_', '-')}={v}" for k, v in TINY.items()]
            p = cli(argv, tmp, want=1, limit=240)
        expect(want in p.stderr, f"no clear message: {p.stderr[-200:]}")
        expect(Pool(tmp / "store").read("daily_metrics").num_rows == 0, "the day was recorded")

    return case


def partial_failures_rerun(tmp: Path) -> None:
    from vlmvac.pipeline.day import Day
    from vlmvac.pipeline.runs import day_done

    with OpenAIStub([Error(400)] + [Error(500)] * 5, default=Reply(GOOD)) as stub:
        c = cfg(tmp, teacher="openai", teacher_base_url=stub.base_url, gate_threshold=1.0)
        c.audit_fraction, c.teacher_concurrency = 0.0, 1
        row = Day.run(c, 1)
        expect(row["failed"] == 2 and row["queries"] == 4, f"counted {row}")
        expect(not day_done(c, 1), "a day with failed requests counted as done")
        row = Day.run(c, 1)
        expect(row["failed"] == 0 and day_done(c, 1), "the failed frames were not asked again")


def cache_endpoint_and_garbage(tmp: Path) -> None:
    from vlmvac.teacher import CachedTeacher, OpenAIVLM, ReplyCache, TeacherBadReply

    cache, f = ReplyCache(tmp / "cache"), frames(1)[0]
    with OpenAIStub([Raw(b"<html></html>")], default=Reply(GOOD)) as a:
        t = CachedTeacher(OpenAIVLM(base_url=a.base_url, api_key="sk-x"), cache)
        try:
            t.ask(f)
            raise Outcome("silent", "an HTML 200 was taken as an answer")
        except TeacherBadReply:
            pass
        expect(len(cache) == 0, "garbage was cached")
        t.ask(f)
        with OpenAIStub(default=Reply("crumbs, suck, 1, gray carpet")) as b:
            CachedTeacher(OpenAIVLM(base_url=b.base_url, api_key="sk-x"), cache).ask(f)
            expect(len(b.requests) == 1, "another endpoint was answered from the cache")


def huge_reply(tmp: Path) -> None:
    from vlmvac.pool.rows import experience_row, run_keys
    from vlmvac.teacher import SimulatedGrounder, query_frames

    with OpenAIStub(default=Reply("nail, avoid, 1, " + "wood " * 400_000)) as stub:
        from vlmvac.teacher import OpenAIVLM

        [r] = query_frames(
            frames(1), OpenAIVLM(base_url=stub.base_url, api_key="sk-x"), SimulatedGrounder()
        )
    expect(r.status == "parse_error", f"a 2 MB reply is {r.status}")
    row = experience_row(run_keys("r", "naive", 0, 1), r, "ab" * 32, False, None)
    expect(len(row["raw_answer"]) < 5000, "a 2 MB raw answer stored whole")


def teacher_cases(tmp_root: Path) -> Cases:
    """A broken teacher endpoint: the breaker, failed days, the cache, huge replies."""
    stub = [
        ("401", Error(401), {}),
        ("403", Error(403), {}),
        ("unknown model 404", Error(404), {}),
        ("500s", Error(500), {"max_retries": 2}),
        ("empty 200", Raw(b""), {}),
        ("HTML 200", Raw(b"<html>hi</html>"), {}),
        ("JSON not a completion", Raw(b'{"a": 1}', "application/json"), {}),
        ("not JSON", Raw(b"{", "application/json"), {}),
        ("hang", Hang(5), {"timeout_s": 0.2}),
    ]
    out: Cases = [(f"teacher breaker: {n}", teacher_breaker(a, **kw), 60) for n, a, kw in stub]
    out.append(
        ("teacher breaker: connection refused", teacher_breaker(Reply(GOOD), dead_url()), 60)
    )
    out.append(("day with a 401 teacher", teacher_day(Error(401), "HTTP 401"), 300))
    out.append(("day with a hanging teacher", teacher_day(Hang(5), "TeacherTimeout"), 300))
    out += [
        ("a few failures: not done, re-asked", partial_failures_rerun, 120),
        ("reply cache: endpoint and garbage", cache_endpoint_and_garbage, 60),
        ("a 2 MB reply", huge_reply, 60),
    ]
    return out


# ---------------------------------------------------------------- deadlines on teacher waits


def _timed_batch(action, limit: float, **kw) -> tuple[list, int, float]:
    """query_frames over 8 frames (4 in flight, breaker 5) against `action`: results, requests, s."""
    from vlmvac.deadline import pause
    from vlmvac.teacher import OpenAIVLM, SimulatedGrounder, query_frames

    with OpenAIStub(default=action) as stub:
        vlm = OpenAIVLM(base_url=stub.base_url, api_key="sk-x", sleep=pause, **kw)
        t0 = time.monotonic()
        res = query_frames(frames(8), vlm, SimulatedGrounder(), concurrency=4, breaker=5)
        took = time.monotonic() - t0
        asked = len(stub.requests)
    expect(all(r.status == "failed" for r in res), "a failure recorded as an answer")
    expect(took < limit, f"took {took:.1f} s, bound {limit:g} s", "hung")
    return res, asked, took


def teacher_bounded(action, limit: float, says: str, **kw) -> Callable[[Path], None]:
    """8 frames against a broken endpoint end within `limit` s, each failure saying `says`."""

    def case(tmp: Path) -> None:
        res, _, _ = _timed_batch(action, limit, **kw)
        expect(any(says in r.error_text for r in res), f"no {says!r}: {res[0].error_text[:200]}")

    return case


def retry_after_an_hour(tmp: Path) -> None:
    res, asked, _ = _timed_batch(rate_limited(3600), 3)
    expect(asked <= 4, f"{asked} requests after a Retry-After of an hour")
    expect(
        any("Retry-After" in r.error_text and "3600" in r.error_text for r in res),
        res[0].error_text[:200],
    )


def retry_of_a_stopped_day(tmp: Path) -> None:
    """The query-teacher task does not ask a day again once its breaker opened."""
    with OpenAIStub(default=Error(500)) as stub:
        argv = ["day", "--day", "1", "--teacher", "openai", "--teacher-base-url"]
        argv += [stub.base_url, "--gate-threshold", "1", "--audit-fraction", "0"]
        argv += ["--teacher-timeout-s", "0.2", "--teacher-breaker", "2"]
        argv += ["--teacher-concurrency", "1", "--storage", str(tmp / "store")]
        argv += [f"--{k.replace('_', '-')}={v}" for k, v in TINY.items()]
        p = cli(argv, tmp, want=1, limit=240)
        asked = len(stub.requests)
    expect("circuit breaker" in p.stderr, f"no clear message: {p.stderr[-200:]}")
    expect(asked == 6, f"{asked} requests: 2 frames x 3 tries once is 6 (the task retried?)")


def non_ascii_key(tmp: Path) -> None:
    from vlmvac.teacher import OpenAIVLM, TeacherError

    key = "sk-caf\u00e9\u201d"
    try:
        OpenAIVLM(base_url=dead_url(), api_key=key)
    except TeacherError as e:
        expect("non-ASCII" in str(e) and key not in str(e), str(e)[:200])
    else:
        raise Outcome("silent", "a non-ASCII key was accepted")


def infinite_timeout(tmp: Path) -> None:
    from vlmvac.teacher import OpenAIVLM, TeacherError

    try:
        OpenAIVLM(base_url=dead_url(), api_key="sk-x", timeout_s=float("inf"))
    except TeacherError as e:
        expect("finite" in str(e), str(e)[:200])
    else:
        raise Outcome("silent", "timeout_s=inf was accepted")


def sigterm_in_a_backoff(tmp: Path) -> None:
    from test_teacher_deadlines import test_sigterm_stops_a_backfill_in_a_backoff_within_5_s as t

    home = tmp / "prefect-home"  # empty: the command's temporary server migrates it itself
    home.mkdir()
    try:
        t(tmp, home)
    except AssertionError as e:
        raise Outcome("hung", str(e)[:300]) from None


def deadline_cases(tmp_root: Path) -> Cases:
    """Issue 20's hung teachers: each fails within its bound (small timeouts)."""
    drip, dead = Drip(GOOD, interval_s=1.0), Hang(60)
    return [
        ("teacher drips its body 1 byte/s", teacher_bounded(drip, 6, "Timeout", timeout_s=0.5), 30),
        ("teacher never sends headers", teacher_bounded(dead, 5, "Timeout", timeout_s=0.3), 30),
        ("429 forever", teacher_bounded(rate_limited(), 12, "HTTP 429", backoff_s=0.1), 30),
        ("429 with Retry-After 3600", retry_after_an_hour, 30),
        ("500 forever", teacher_bounded(Error(500), 12, "HTTP 500", backoff_s=0.1), 30),
        ("query-teacher retry after the breaker", retry_of_a_stopped_day, 300),
        ("SIGTERM in a 429 backoff", sigterm_in_a_backoff, 300),
        ("non-ASCII API key", non_ascii_key, 30),
        ("--teacher-timeout-s inf in the client", infinite_timeout, 30),
    ]
