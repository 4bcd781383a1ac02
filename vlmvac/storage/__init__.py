"""Where a run's files live: a local folder, or an fsspec URL such as `s3://bucket/prefix`.

A storage root is a `pathlib.Path` for local storage (so local behaviour and speed are exactly
those of plain files: atomic temp-file + fsync + os.replace writes) or a `RemotePath` for object
storage. Both support `/`, `name`, `parent`, `exists()`, `is_file()`, `is_dir()`, `glob()`,
`read_bytes()` and `mkdir()`; the writes go through `write_bytes`/`upload_file` here. On object
storage every write is one PUT of a whole object, so no reader ever sees half of one.

S3 endpoints and credentials come the standard AWS way (`AWS_ENDPOINT_URL`,
`AWS_ACCESS_KEY_ID`, `AWS_SECRET_ACCESS_KEY`, `AWS_DEFAULT_REGION`, `AWS_PROFILE`), so MinIO,
Ceph and R2 work; s3fs needs the `fleet` extra.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from vlmvac.errors import ClearError

_FS_LOCK = threading.Lock()
_FILESYSTEMS: dict[tuple, Any] = {}


class RemotePath:
    """A file or prefix in an fsspec filesystem, named by its URL (`s3://bucket/key/...`)."""

    __slots__ = ("path", "protocol")

    def __init__(self, url: str) -> None:
        protocol, sep, rest = str(url).partition("://")
        if not sep or not protocol:
            raise ValueError(f"not a storage URL: {url!r} (expected PROTOCOL://...)")
        self.protocol = protocol.lower()
        self.path = rest.strip("/")  # the path as the filesystem names it: bucket/key
        if not self.path:
            raise ValueError(f"storage URL {url!r} names no bucket")

    def __str__(self) -> str:
        return f"{self.protocol}://{self.path}"

    def __repr__(self) -> str:
        return f"RemotePath({str(self)!r})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, RemotePath) and str(self) == str(other)

    def __hash__(self) -> int:
        return hash(str(self))

    def __truediv__(self, part: str | os.PathLike) -> RemotePath:
        part = os.fspath(part) if isinstance(part, os.PathLike) else str(part)
        return RemotePath(f"{self}/{part.strip('/')}")

    @property
    def name(self) -> str:
        """The last component of the path."""
        return self.path.rsplit("/", 1)[-1]

    @property
    def stem(self) -> str:
        """The name without its last suffix."""
        name = self.name
        return name.rsplit(".", 1)[0] if "." in name[1:] else name

    @property
    def suffix(self) -> str:
        """The last suffix of the name ('' if none)."""
        return self.name[len(self.stem) :]

    @property
    def parent(self) -> RemotePath:
        """The prefix one level up (a bucket is its own parent)."""
        head = self.path.rsplit("/", 1)[0] if "/" in self.path else self.path
        return RemotePath(f"{self.protocol}://{head}")

    @property
    def parts(self) -> tuple[str, ...]:
        """The path's components, the URL's protocol first (as a Path's anchor)."""
        return (f"{self.protocol}://", *self.path.split("/"))

    @property
    def parents(self) -> list[RemotePath]:
        """Every prefix above this one, nearest first."""
        out, p = [], self
        while "/" in p.path:
            p = p.parent
            out.append(p)
        return out

    def with_name(self, name: str) -> RemotePath:
        """This path with its last component replaced."""
        return self.parent / name

    def with_suffix(self, suffix: str) -> RemotePath:
        """This path with its last suffix replaced."""
        return self.with_name(self.stem + suffix)

    def resolve(self) -> RemotePath:
        """Itself (URLs are absolute)."""
        return self

    def is_absolute(self) -> bool:
        """Always True: a URL is absolute."""
        return True

    def relative_to(self, other: RemotePath) -> str:
        """This path relative to the prefix `other`."""
        base = other.path + "/"
        if not self.path.startswith(base):
            raise ValueError(f"{self} is not under {other}")
        return self.path[len(base) :]

    @property
    def fs(self) -> Any:
        """The fsspec filesystem of this URL's protocol (one per process and endpoint)."""
        return filesystem(self.protocol)

    def exists(self) -> bool:
        """Whether an object or a non-empty prefix is there."""
        return bool(self.fs.exists(self.path))

    def is_file(self) -> bool:
        """Whether an object is there."""
        return bool(self.fs.isfile(self.path))

    def is_dir(self) -> bool:
        """Whether objects lie under this prefix (object storage has no empty folders)."""
        return bool(self.fs.isdir(self.path))

    def mkdir(self, parents: bool = False, exist_ok: bool = False) -> None:
        """Nothing: object storage has no folders."""

    def glob(self, pattern: str) -> list[RemotePath]:
        """The objects under this prefix that match `pattern`, sorted."""
        found = self.fs.glob(f"{self.path}/{pattern}")
        return [RemotePath(f"{self.protocol}://{p}") for p in sorted(found)]

    def rglob(self, pattern: str) -> list[RemotePath]:
        """The objects at any depth under this prefix whose name matches `pattern`."""
        return self.glob(f"**/{pattern}")

    def read_bytes(self) -> bytes:
        """The object's bytes (FileNotFoundError when absent)."""
        return self.fs.cat_file(self.path)

    def read_text(self, encoding: str = "utf-8", errors: str = "strict") -> str:
        """The object's text."""
        return self.read_bytes().decode(encoding, errors)

    def write_bytes(self, data: bytes) -> None:
        """Store `data` as the whole object in one PUT."""
        self.fs.pipe_file(self.path, data)

    def write_text(self, text: str, encoding: str = "utf-8") -> None:
        """Store `text` as the whole object."""
        self.write_bytes(text.encode(encoding))

    def unlink(self, missing_ok: bool = False) -> None:
        """Delete the object; FileNotFoundError when absent unless `missing_ok`."""
        if not self.fs.isfile(self.path):
            if missing_ok:
                return
            raise FileNotFoundError(str(self))
        self.fs.rm_file(self.path)

    def rmdir(self) -> None:
        """Nothing: an object-storage prefix vanishes with its last object."""


StoragePath = Path | RemotePath


class StorageFull(ClearError, OSError):
    """No space left where a file was being written: the message names it."""


def no_space(e: BaseException) -> bool:
    """Whether `e` (or what it was raised from) says the disk or the quota is full."""
    while e is not None:
        if getattr(e, "errno", None) in (errno.ENOSPC, errno.EDQUOT):
            return True
        text = str(e)
        # torch.save's zip writer reports a failed write as a position mismatch
        if "No space left" in text or "Disk quota exceeded" in text or "unexpected pos" in text:
            return True
        e = e.__cause__ or e.__context__
    return False


@contextlib.contextmanager
def space_checked(path: object) -> Iterator[None]:
    """Inside, a write that fails for want of space raises StorageFull naming `path`."""
    try:
        yield
    except StorageFull:
        raise
    except Exception as e:
        if not no_space(e):
            raise
        full = StorageFull(
            f"no space left on the storage writing {path}: nothing was half-written; free some "
            "space and run again"
        )
        full.errno = errno.ENOSPC
        raise full from None


def filesystem(protocol: str) -> Any:
    """An fsspec filesystem for `protocol`, listing-cache off so other writers' objects show.

    For s3, `AWS_ENDPOINT_URL` is passed to s3fs as `endpoint_url` explicitly (botocore reads it
    too, but older s3fs/aiobotocore pairs did not); the rest of the AWS configuration (keys,
    region, profile) is read by botocore itself.
    """
    opts: dict[str, Any] = {"use_listings_cache": False}
    if protocol in ("s3", "s3a"):
        endpoint = os.environ.get("AWS_ENDPOINT_URL_S3") or os.environ.get("AWS_ENDPOINT_URL")
        if endpoint:
            opts["endpoint_url"] = endpoint
    key = (protocol, tuple(sorted(opts.items())), os.getpid())
    with _FS_LOCK:
        fs = _FILESYSTEMS.get(key)
        if fs is None:
            try:
                import fsspec

                fs = _FILESYSTEMS[key] = fsspec.filesystem(protocol, **opts)
            except ImportError as e:
                raise ImportError(
                    f"storage {protocol}:// needs its fsspec driver: pip install -e '.[fleet]' ({e})"
                ) from None
    return fs


def arrow_filesystem(protocol: str) -> Any:
    """pyarrow's native filesystem for `protocol` (C++ client, parallel reads; one per process).

    s3/s3a get `S3FileSystem` with `AWS_ENDPOINT_URL` (or `AWS_ENDPOINT_URL_S3`) as the endpoint
    and the region of `AWS_DEFAULT_REGION`/`AWS_REGION` (us-east-1 for an endpoint without one;
    AWS itself otherwise finds it in the profile); keys and profiles come from the AWS SDK's own
    chain. Other protocols get fsspec's filesystem wrapped for pyarrow.
    """
    # pyarrow is imported here, not at the top: every command imports this module, few read Parquet
    import pyarrow.fs as pafs

    endpoint = os.environ.get("AWS_ENDPOINT_URL_S3") or os.environ.get("AWS_ENDPOINT_URL") or ""
    region = os.environ.get("AWS_DEFAULT_REGION") or os.environ.get("AWS_REGION") or ""
    key = ("arrow", protocol, endpoint, region, os.getpid())
    with _FS_LOCK:
        fs = _FILESYSTEMS.get(key)
    if fs is not None:
        return fs
    if protocol in ("s3", "s3a"):
        scheme, sep, host = endpoint.partition("://")
        opts: dict[str, Any] = {"connect_timeout": 5.0, "request_timeout": 30.0}
        if region or endpoint:
            opts["region"] = region or "us-east-1"
        if sep:
            opts |= {"scheme": scheme, "endpoint_override": host.rstrip("/")}
        elif endpoint:
            opts["endpoint_override"] = endpoint
        fs = pafs.S3FileSystem(**opts)
    else:
        fs = pafs.PyFileSystem(pafs.FSSpecHandler(filesystem(protocol)))
    with _FS_LOCK:
        return _FILESYSTEMS.setdefault(key, fs)


def location(value: str | os.PathLike | RemotePath) -> StoragePath:
    """A storage path from a local path, `file://PATH` or `PROTOCOL://...` (s3://bucket/prefix)."""
    if isinstance(value, (Path, RemotePath)):
        return value
    text = os.fspath(value) if isinstance(value, os.PathLike) else str(value)
    if text.startswith("file://"):
        return Path(text.removeprefix("file://"))
    if "://" in text:
        return RemotePath(text)
    return Path(text)


def is_remote(path: object) -> bool:
    """Whether `path` is in object storage (not a local file)."""
    return isinstance(path, RemotePath)


def write_bytes(path: StoragePath, data: bytes) -> None:
    """Store `data` at `path` whole: locally a temp file, fsync and os.replace; remotely one PUT."""
    if isinstance(path, RemotePath):
        path.write_bytes(data)
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def upload_file(local: str | os.PathLike, path: StoragePath) -> None:
    """Move the local file `local` to `path` (a rename locally; one upload, then delete, remotely)."""
    if isinstance(path, RemotePath):
        try:
            path.fs.put_file(os.fspath(local), path.path)
        finally:
            Path(local).unlink(missing_ok=True)
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    os.replace(local, path)


def scratch_file(path: StoragePath, suffix: str = ".partial") -> Path:
    """A local path to write `path`'s new content to before `upload_file` (beside it locally,
    in the system temp dir for remote storage)."""
    tag = f"{os.getpid()}-{threading.get_ident()}"
    if isinstance(path, RemotePath):
        fd, tmp = tempfile.mkstemp(prefix=f"vlmvac-{path.stem}.{tag}.", suffix=suffix)
        os.close(fd)
        return Path(tmp)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path.with_name(f"{path.stem}.{tag}{suffix}")


@contextlib.contextmanager
def local_copy(path: StoragePath) -> Iterator[Path]:
    """A local file with `path`'s content (itself when local; a temp download when remote)."""
    if not isinstance(path, RemotePath):
        yield path
        return
    fd, tmp = tempfile.mkstemp(prefix=f"vlmvac-{path.stem}.", suffix=path.suffix)
    os.close(fd)
    try:
        path.fs.get_file(path.path, tmp)
        yield Path(tmp)
    finally:
        Path(tmp).unlink(missing_ok=True)


def remove_tree(path: StoragePath) -> None:
    """Delete everything under `path` (a folder or a prefix); nothing when absent."""
    if isinstance(path, RemotePath):
        if path.fs.exists(path.path):
            path.fs.rm(path.path, recursive=True)
        return
    shutil.rmtree(path, ignore_errors=True)


def sql_path(path: StoragePath) -> str:
    """`path` as DuckDB should name it: absolute for local files, the URL for remote ones."""
    return str(path) if isinstance(path, RemotePath) else str(Path(path).resolve())


def register(con: Any, root: StoragePath) -> None:
    """Let DuckDB connection `con` read `root`'s files (a remote root's fsspec filesystem is
    registered: no DuckDB extension is installed or downloaded)."""
    if isinstance(root, RemotePath):
        fs = root.fs
        names = fs.protocol if isinstance(fs.protocol, (tuple, list)) else (fs.protocol,)
        if not any(con.filesystem_is_registered(n) for n in names):
            con.register_filesystem(fs)
