"""Who the play server answers: its Host and Origin checks.

A page of another site must not reach the game: neither by opening a websocket to it from
the browser (the ``Origin`` header names that site) nor by DNS rebinding (a name of that
site resolved to 127.0.0.1: the ``Host`` header names it). By default the server answers
only a ``Host`` of its own address or a loopback name (``localhost``, ``127.0.0.1``,
``[::1]``) on the port it serves, and a websocket only without an ``Origin`` (not a browser)
or from such a page. ``allow_hosts`` / ``allow_origins`` (``--allow-host``,
``--allow-origin``) add to these; ``*`` allows any.

A refused HTTP request gets 400 (its host) or 403 (its origin) with the reason; a refused
websocket is closed with 1008 (policy violation) before it is accepted, so no game starts.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable
from typing import Any
from urllib.parse import urlsplit

LOOPBACK = ("localhost", "127.0.0.1", "[::1]")
POLICY_VIOLATION = 1008
DEFAULT_PORTS = {"http": 80, "ws": 80, "https": 443, "wss": 443}
MAX_LOGGED = 100  # distinct refusals logged; later ones are refused without a line

_NAME = re.compile(r"^(\[[0-9a-f:.]+\]|[a-z0-9_.-]+)(?::([0-9]{1,5}))?$")


def split_host(value: str) -> tuple[str, int | None] | None:
    """``NAME[:PORT]`` (NAME: a host name, an IPv4 address or a bracketed IPv6 one),
    lowercased; None when it is none of these."""
    match = _NAME.match(value.strip().lower())
    if match is None:
        return None
    port = None if match[2] is None else int(match[2])
    if port is not None and not 0 < port <= 65535:
        return None
    return match[1], port


def check_allow_host(value: str) -> str:
    """An ``--allow-host`` entry: ``*``, ``NAME`` (on the served port) or ``NAME:PORT``."""
    if value.strip() == "*" or split_host(value) is not None:
        return value.strip().lower()
    raise ValueError(
        f"--allow-host {value!r}: must be a host name or address, optionally with :PORT "
        "(e.g. mybox.lan, 192.168.1.5:8765, [::1]), or * for any"
    )


def split_origin(value: str) -> tuple[str, str] | None:
    """An origin ``SCHEME://NAME[:PORT]`` as (scheme, ``NAME:PORT``, the port made explicit);
    None when it is not one (a path, no host, ``null``)."""
    try:
        url = urlsplit(value.strip().lower())
    except ValueError:
        return None
    host = split_host(url.netloc) if url.netloc and "@" not in url.netloc else None
    if url.scheme not in DEFAULT_PORTS or host is None or url.path not in ("", "/"):
        return None
    if url.query or url.fragment:
        return None
    name, port = host
    return url.scheme, f"{name}:{DEFAULT_PORTS[url.scheme] if port is None else port}"


def check_allow_origin(value: str) -> str:
    """An ``--allow-origin`` entry: ``*`` or ``SCHEME://NAME[:PORT]``."""
    if value.strip() == "*":
        return "*"
    origin = split_origin(value)
    if origin is None:
        raise ValueError(
            f"--allow-origin {value!r}: must be an origin, http(s)://NAME[:PORT] with no "
            "path (e.g. http://mybox.lan:8765), or * for any"
        )
    return "{}://{}".format(*origin)


class HostOriginGuard:
    """ASGI middleware refusing the requests and websockets of other hosts and origins."""

    def __init__(
        self,
        app: Any,
        allow_hosts: Iterable[str] = (),
        allow_origins: Iterable[str] = (),
        log: Callable[[str], None] | None = None,
    ):
        self.app, self.log = app, log
        self.allow_hosts = [check_allow_host(h) for h in allow_hosts]
        self.allow_origins = [check_allow_origin(o) for o in allow_origins]
        self._logged: set[str] = set()

    # ------------------------------------------------------------------ the rules
    def _served(self, scope: dict) -> tuple[str | None, int | None]:
        server = scope.get("server")
        if not server:
            return None, None
        name, port = str(server[0]).lower(), server[1]
        return (f"[{name}]" if ":" in name else name), port

    def host_allowed(self, name: str, port: int, scope: dict) -> bool:
        """``name:port`` is the server's own address, a loopback name on the served port, or
        one of ``allow_hosts``."""
        served_name, served_port = self._served(scope)
        if (name in LOOPBACK or name == served_name) and served_port in (None, port):
            return True
        for entry in self.allow_hosts:
            if entry == "*":
                return True
            allowed = split_host(entry)
            if allowed is not None and allowed[0] == name:
                if allowed[1] == port or (allowed[1] is None and served_port in (None, port)):
                    return True
        return False

    def refusal(self, scope: dict) -> tuple[int, str] | None:
        """(HTTP status, reason) when the request is refused; None when it is answered."""
        headers = {k.lower(): v for k, v in scope.get("headers", [])}
        raw_host = headers.get(b"host", b"").decode("latin-1")
        host = split_host(raw_host)
        if host is not None:
            port = host[1] if host[1] is not None else DEFAULT_PORTS.get(scope.get("scheme"), 80)
            if not self.host_allowed(host[0], port, scope):
                host = None
        if host is None:
            return 400, f"host {raw_host[:40]!r} is not allowed (see betrans play --allow-host)"
        if b"origin" not in headers:
            return None  # not a browser's cross-site request: the host check is enough
        raw_origin = headers[b"origin"].decode("latin-1")
        origin = split_origin(raw_origin)
        if "*" in self.allow_origins or (
            origin is not None and "{}://{}".format(*origin) in self.allow_origins
        ):
            return None
        if origin is not None:
            name, _, port = origin[1].rpartition(":")
            if self.host_allowed(name, int(port), scope):
                return None
        return 403, f"origin {raw_origin[:40]!r} is not allowed (see betrans play --allow-origin)"

    # ------------------------------------------------------------------ ASGI
    async def __call__(self, scope: dict, receive: Callable, send: Callable) -> None:
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        refused = self.refusal(scope)
        if refused is None:
            return await self.app(scope, receive, send)
        status, reason = refused
        if self.log is not None and reason not in self._logged:
            if len(self._logged) < MAX_LOGGED:
                self._logged.add(reason)
                what = "websocket" if scope["type"] == "websocket" else "request"
                self.log(f"refused a {what}: {reason}")
        if scope["type"] == "websocket":  # before accepting it: no game is made
            short = reason.encode()[:123].decode(errors="ignore")  # a close reason's limit
            await send({"type": "websocket.close", "code": POLICY_VIOLATION, "reason": short})
            return
        body = f"{reason}\n".encode()
        await send(
            {
                "type": "http.response.start",
                "status": status,
                "headers": [
                    (b"content-type", b"text/plain; charset=utf-8"),
                    (b"content-length", str(len(body)).encode()),
                ],
            }
        )
        await send({"type": "http.response.body", "body": body})
