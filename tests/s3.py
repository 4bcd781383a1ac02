"""A real S3 server on loopback for tests: moto's server on 127.0.0.1, in its own process.

`tests/conftest.py` starts one per session (`s3_server`) and gives each test that asks for
`s3_storage` a fresh `s3://BUCKET/PREFIX` URL with the AWS_* variables pointing at the server
(set with monkeypatch, so subprocesses inherit them and other tests never see them).
"""

from __future__ import annotations

import contextlib
import logging
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
import uuid
from collections.abc import Iterator

BUCKET = "vlmvac-test"
# what botocore and s3fs read: the server's address and dummy credentials
CREDENTIALS = {
    "AWS_ACCESS_KEY_ID": "testing",
    "AWS_SECRET_ACCESS_KEY": "testing",
    "AWS_DEFAULT_REGION": "us-east-1",
    "AWS_EC2_METADATA_DISABLED": "true",
}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def moto_server(process: bool = True) -> Iterator[str]:
    """Run moto's S3 server on a free loopback port; yields its endpoint URL.

    process: in a process of its own (`python -m moto.server`), so that a test's requests never
    wait on the GIL for the server's thread (the in-process S3 tests of test_pool.py ran 18%
    faster); else moto's ThreadedMotoServer in this process, as bench/sql_s3.py's figures were
    measured.
    """
    port = _free_port()
    url = f"http://127.0.0.1:{port}"
    if not process:
        from moto.server import ThreadedMotoServer

        logging.getLogger("werkzeug").setLevel(logging.ERROR)  # a log line per request otherwise
        server = ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
        server.start()
        try:
            yield url
        finally:
            server.stop()
        return
    cmd = [sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_until_up(url, proc, deadline_s=60)
        yield url
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def _wait_until_up(url: str, proc: subprocess.Popen, deadline_s: float) -> None:
    """Return once the server at `url` answers HTTP; RuntimeError when it exits or never does."""
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise RuntimeError(f"moto's server exited with {proc.returncode} before answering")
        try:
            urllib.request.urlopen(url, timeout=1).close()
            return
        except urllib.error.HTTPError:  # an HTTP answer, whatever its status
            return
        except OSError:
            time.sleep(0.1)
    raise RuntimeError(f"moto's server did not answer at {url} within {deadline_s:.0f} s")


def environment(endpoint: str) -> dict[str, str]:
    """The AWS_* variables that point boto3, s3fs and vlmvac at `endpoint`."""
    return {**CREDENTIALS, "AWS_ENDPOINT_URL": endpoint}


def make_bucket(endpoint: str, bucket: str = BUCKET) -> None:
    """Create `bucket` on the server (once; an existing one is kept)."""
    import boto3

    s3 = boto3.client("s3", endpoint_url=endpoint, **_boto_credentials())
    with contextlib.suppress(s3.exceptions.BucketAlreadyOwnedByYou):
        s3.create_bucket(Bucket=bucket)


def list_keys(endpoint: str, prefix: str, bucket: str = BUCKET) -> list[str]:
    """Every object key under `prefix` in `bucket`, listed by boto3 (not through vlmvac)."""
    import boto3

    s3 = boto3.client("s3", endpoint_url=endpoint, **_boto_credentials())
    keys: list[str] = []
    for page in s3.get_paginator("list_objects_v2").paginate(Bucket=bucket, Prefix=prefix):
        keys += [o["Key"] for o in page.get("Contents", [])]
    return keys


def fresh_prefix() -> str:
    """A prefix no other test uses."""
    return f"t-{uuid.uuid4().hex[:10]}"


def _boto_credentials() -> dict[str, str]:
    return {
        "aws_access_key_id": CREDENTIALS["AWS_ACCESS_KEY_ID"],
        "aws_secret_access_key": CREDENTIALS["AWS_SECRET_ACCESS_KEY"],
        "region_name": CREDENTIALS["AWS_DEFAULT_REGION"],
    }
