"""The server's front door: which host names it answers, which pages may drive it, how much
body it reads.

A server on 127.0.0.1 is reachable by every page the user's browser opens (as Jupyter
Server's security notes put it). :class:`Guard` is one ASGI middleware in front of every route
that refuses, before any handler runs:

- a ``Host`` header that is not on the allow-list (DNS rebinding: a page on
  ``rebind.example`` whose name now points at 127.0.0.1): **421**, for every route;
- a browser request from another origin: a request carrying ``Origin`` must be same-origin
  (scheme, host and port of the ``Host`` it was sent to), one carrying ``Sec-Fetch-Site`` must
  say ``same-origin`` or ``none``. This holds for every ``POST`` (the page's actions, and the
  expensive ones a foreign page could use to burn the CPU) and every ``/api/`` read. A request
  with neither header is not a browser's (curl, a script, the test client) and goes on;
  **403**;
- a JSON route (every ``POST`` but the upload) without ``Content-Type: application/json``: a
  page of another origin can send that only after a CORS preflight, which this server never
  answers, so a ``no-cors`` form or ``fetch`` never reaches a handler; **415**;
- an upload without the session's token in ``X-Gal-Token`` (the page reads it from
  ``/api/state``, which only a same-origin page can read); **403**;
- a body over the route's limit, counted while it arrives (the ``receive`` channel is wrapped,
  so neither ``request.stream()`` nor ``request.form()`` can buffer more): **413**.

Hosts allowed (:func:`allowed_hosts`): for a loopback bind ``localhost``, ``127.0.0.1`` and
``[::1]`` with the server's port; for any other bind those plus the machine's own addresses
and the names given with ``--allow-host``.
"""

from __future__ import annotations

import ipaddress
import json
import re
import secrets
import socket
from collections.abc import Awaitable, Callable, Iterable
from typing import Any

from gal_ppl.errors import GalError

__all__ = [
    "LOOPBACK_NAMES",
    "TOKEN_HEADER",
    "BodyTooLarge",
    "Guard",
    "allowed_hosts",
    "is_loopback",
    "machine_addresses",
    "new_token",
    "parse_host",
]

LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")
TOKEN_HEADER = "x-gal-token"
_NAME = re.compile(r"[A-Za-z0-9](?:[A-Za-z0-9-]{0,62})(?:\.[A-Za-z0-9](?:[A-Za-z0-9-]{0,62}))*\.?")

Scope = dict[str, Any]
Receive = Callable[[], Awaitable[dict[str, Any]]]
Send = Callable[[dict[str, Any]], Awaitable[None]]


class BodyTooLarge(Exception):
    """The request body went over the route's limit while it arrived (413)."""

    def __init__(self, limit: int):
        super().__init__(f"request body over the limit of {limit} bytes")
        self.limit = limit


def new_token() -> str:
    """A fresh per-session token (128 bits, URL-safe)."""
    return secrets.token_urlsafe(16)


def is_loopback(host: str) -> bool:
    """Whether a bind address or name is this machine only."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def parse_host(value: str) -> tuple[str, int | None] | None:
    """``"Name:8000"`` -> ``("name", 8000)``, ``"[::1]:80"`` -> ``("::1", 80)``,
    ``"localhost"`` -> ``("localhost", None)``; None when it is not a host header at all."""
    value = value.strip().lower()
    if value.startswith("["):
        end = value.find("]")
        if end < 0:
            return None
        name, rest = value[1:end], value[end + 1:]
        try:
            ipaddress.IPv6Address(name)
        except ValueError:
            return None
    else:
        name, sep, port = value.partition(":")
        rest = sep + port
        if ":" in port:
            return None
    if rest and not (rest.startswith(":") and rest[1:].isdigit() and len(rest) <= 6):
        return None
    if not name:
        return None
    return name, (int(rest[1:]) if rest else None)


def machine_addresses() -> set[str]:
    """This machine's own addresses (best effort, no packet sent): those of its host name and
    the source address of its default routes."""
    found: set[str] = set()
    for name in {socket.gethostname(), socket.getfqdn()}:
        try:
            for info in socket.getaddrinfo(name, None):
                found.add(str(info[4][0]).split("%")[0])
        except OSError:
            pass
    for family, probe in ((socket.AF_INET, "192.0.2.1"), (socket.AF_INET6, "2001:db8::1")):
        try:
            with socket.socket(family, socket.SOCK_DGRAM) as s:
                s.connect((probe, 9))  # UDP connect: picks a route, sends nothing
                found.add(str(s.getsockname()[0]).split("%")[0])
        except OSError:
            pass
    return {a.lower() for a in found}


def allowed_hosts(bind: str, port: int | None, extra: Iterable[str] = ()) -> list[tuple[str, int | None]]:
    """The ``(name, port)`` pairs the server answers to (port None: any). A loopback bind:
    the loopback names; another bind: those, the bind address itself (unless a wildcard),
    the machine's addresses, and ``extra`` (``NAME`` or ``NAME:PORT``; refused when not a
    host name or address)."""
    names = set(LOOPBACK_NAMES)
    pairs: set[tuple[str, int | None]] = set()
    if not is_loopback(bind):
        if bind not in ("0.0.0.0", "::", ""):
            names.add(bind.strip("[]").lower())
        names |= machine_addresses()
        names.add(socket.gethostname().lower())
    for e in extra:
        parsed = parse_host(e)
        if parsed is None or not (_NAME.fullmatch(parsed[0]) or _is_ip(parsed[0])):
            raise GalError(f"--allow-host {e!r} is not a host name or address (NAME or NAME:PORT)")
        pairs.add((parsed[0].rstrip("."), parsed[1] if parsed[1] is not None else port))
    pairs |= {(n, port) for n in names}
    return sorted(pairs, key=lambda p: (p[0], p[1] or 0))


def _is_ip(name: str) -> bool:
    try:
        ipaddress.ip_address(name)
        return True
    except ValueError:
        return False


def _header(scope: Scope, name: bytes) -> str | None:
    for k, v in scope.get("headers", []):
        if k == name:
            return v.decode("latin-1")
    return None


class Guard:
    """ASGI middleware enforcing the module docstring's rules in front of ``app``.

    ``hosts``: the allowed ``(name, port)`` pairs (:func:`allowed_hosts`); ``json_routes``:
    paths whose ``POST`` must be JSON, at most ``max_json_bytes``; ``upload_routes``: paths
    that must carry ``token``, at most ``max_upload_bytes`` (plus a little for the form's
    framing). Other ``POST`` paths get the JSON rules too.
    """

    def __init__(self, app: Any, *, hosts: Iterable[tuple[str, int | None]], token: str,
                 upload_routes: Iterable[str] = (), max_json_bytes: int = 64 * 1024,
                 max_upload_bytes: int = 32 * 1024 * 1024):
        self.app = app
        self.hosts = {(n.lower(), p) for n, p in hosts}
        self.token = token
        self.upload_routes = set(upload_routes)
        self.max_json_bytes = max_json_bytes
        self.max_upload_bytes = max_upload_bytes

    def host_allowed(self, host: str | None, scheme: str) -> bool:
        parsed = parse_host(host) if host else None
        if parsed is None:
            return False
        name, port = parsed
        if port is None:
            port = 443 if scheme in ("https", "wss") else 80
        return (name, port) in self.hosts or (name, None) in self.hosts

    @staticmethod
    async def _refuse(send: Send, status: int, message: str) -> None:
        body = json.dumps({"error": message}).encode()
        await send({"type": "http.response.start", "status": status,
                    "headers": [(b"content-type", b"application/json"),
                                (b"content-length", str(len(body)).encode())]})
        await send({"type": "http.response.body", "body": body})

    def cross_site(self, scope: Scope, host: str) -> str | None:
        """Why a browser request is refused as cross-site, or None."""
        origin = _header(scope, b"origin")
        if origin is not None:
            scheme = scope.get("scheme", "http")
            if origin.strip().lower() != f"{scheme}://{host.strip().lower()}":
                return f"requests from another origin ({origin[:80]!r}) are refused"
        site = _header(scope, b"sec-fetch-site")
        if site is not None and site.strip().lower() not in ("same-origin", "none"):
            return f"requests from another site (Sec-Fetch-Site: {site[:40]!r}) are refused"
        return None

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        host = _header(scope, b"host")
        if not self.host_allowed(host, scope.get("scheme", "http")):
            if scope["type"] == "websocket":
                await send({"type": "websocket.close", "code": 1008})
                return
            shown = (host or "")[:80]
            await self._refuse(send, 421, f"this server does not answer to the host name {shown!r}; "
                                          "start it with --allow-host NAME to allow a name")
            return
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        method = scope.get("method", "GET").upper()
        path = scope.get("path", "")
        writes = method not in ("GET", "HEAD", "OPTIONS")
        if writes or path.startswith("/api/"):
            why = self.cross_site(scope, host or "")
            if why:
                await self._refuse(send, 403, why)
                return
        if not writes:
            await self.app(scope, receive, send)
            return
        if path in self.upload_routes:
            given = _header(scope, TOKEN_HEADER.encode()) or ""
            if not secrets.compare_digest(given.encode("latin-1"), self.token.encode()):
                await self._refuse(send, 403, "an upload needs the page's session token (header X-Gal-Token, "
                                              "from GET /api/state)")
                return
            limit = self.max_upload_bytes + 64 * 1024  # the form's boundaries and small fields
        else:
            ctype = (_header(scope, b"content-type") or "").split(";")[0].strip().lower()
            if ctype != "application/json":
                await self._refuse(send, 415, "this address takes a JSON body (Content-Type: application/json)")
                return
            limit = self.max_json_bytes
        length = _header(scope, b"content-length")
        if length is not None and length.strip().isdigit() and int(length) > limit:
            await self._refuse(send, 413, f"request body of {int(length)} bytes is over the limit of {limit} bytes")
            return
        seen = 0

        async def counted() -> dict[str, Any]:
            nonlocal seen
            message = await receive()
            if message.get("type") == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    raise BodyTooLarge(limit)
            return message

        await self.app(scope, counted, send)
