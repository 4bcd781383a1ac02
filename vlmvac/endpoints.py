"""What an OpenAI-compatible endpoint's URL may be: http(s), a host, no credentials, no query."""

from __future__ import annotations

import re
from urllib.parse import urlsplit, urlunsplit

_USERINFO = re.compile(r"^([^:/?#]*:)?//[^/?#]*@")


def url_problem(url: str) -> str:
    """Why `url` is not an http(s) endpoint URL ("" when it is one); a user or password, a query
    or a fragment in it (never shown) is refused."""
    shown = _USERINFO.sub(r"\1//***@", url)
    if shown != url:
        # it would be stored in the run's config and logged; the key has a place of its own
        return (
            f"{shown!r} carries a user or password before its host: give the API key in "
            "OPENAI_API_KEY (or --teacher-api-key-secret), never in the URL"
        )
    try:
        u = urlsplit(url)
        host = u.hostname
        u.port  # noqa: B018  (a bad port raises here)
    except ValueError as e:
        return f"{url!r} is not a URL ({e}); e.g. http://localhost:11434/v1"
    if u.scheme not in ("http", "https") or not host:
        return f"{url!r} is not an http(s) URL; e.g. http://localhost:11434/v1"
    if "?" in url or "#" in url:
        # the client appends /chat/completions after it, into the query; and a query is where
        # some gateways take a key, which the run's config would store
        shown = urlunsplit(u._replace(query="", fragment=""))
        return (
            f"{shown!r} is followed by a query or fragment (not shown): the client would append "
            "/chat/completions after it; give the endpoint's path alone, and the API key in "
            "OPENAI_API_KEY (or --teacher-api-key-secret)"
        )
    return ""
