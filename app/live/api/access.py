"""Who may drive the robot: the origins, hosts and (beyond loopback) the token that the API and the viewer accept.

A browser on the same machine runs pages from every web site the user visits, and binding to 127.0.0.1 does not
stop those pages from sending requests to us.  So every request is checked here, for both ports:

- **Host** (DNS rebinding): the ``Host`` header must name one of the served addresses, unless a token is in use.
- **Origin** (cross-site requests, including ``no-cors`` fetches and form posts that need no preflight): a request
  that changes state (any method but GET/HEAD/OPTIONS) and the viewer's websocket handshake are refused when they
  carry an ``Origin`` that is not one of ours (``null`` included) or ``Sec-Fetch-Site: cross-site``.  So is a GET
  of an expensive resource (``EXPENSIVE``: the log's exports): a foreign page cannot read the answer, but its
  request would make the server build it.  Clients that are not browsers (curl, scripts) send no Origin and pass.
- The Foxglove bridge's port (``serve --foxglove-port``) follows the same rules at its WebSocket handshake
  (:meth:`Access.foxglove_refusal`), with the Foxglove web app's origin accepted besides ours.
- **Token** (``--host`` beyond loopback): a random token printed at start; the API takes it as
  ``Authorization: Bearer <token>``, ``?token=<token>`` or the ``ctr_token`` cookie that ``GET /?token=`` sets.  The
  viewer's websocket takes the cookie (cookies are shared by all ports of a host), so the printed viewer link goes
  through the API once: ``http://host:api/view?token=…`` sets the cookie and redirects to the viewer.

:class:`Access` holds the rules; :class:`AccessGuard` applies them as ASGI middleware, ``app.live.view.client_guard`` at the
websocket handshake.
"""

from __future__ import annotations

import hmac
import ipaddress
import secrets
import socket
from http.cookies import SimpleCookie
from urllib.parse import parse_qs

from fastapi.responses import JSONResponse

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
EXPENSIVE = ("/api/log.", "/api/events.json")  # path prefixes of GETs that make the server build a file
COOKIE = "ctr_token"
FOXGLOVE_ORIGINS = frozenset({"https://app.foxglove.dev"})  # the Foxglove web app (the bridge's port accepts it)
MAX_BODY = 1 << 20  # bytes: every request body the API takes is a few hundred bytes


def is_loopback(host: str) -> bool:
    if host in ("localhost", ""):
        return host == "localhost"
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def local_addresses(host: str) -> list[str]:
    """The names under which this server can be reached when bound to ``host`` (first one: the one to print)."""
    if host in ("0.0.0.0", "::", ""):
        names = []
        try:  # the address of the interface with the default route (no packet is sent)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.connect(("192.0.2.1", 9))
                names.append(s.getsockname()[0])
        except OSError:
            pass
        hn = socket.gethostname()
        names += [hn, socket.getfqdn()]
        try:
            names += socket.gethostbyname_ex(hn)[2]
        except OSError:
            pass
        names += ["127.0.0.1", "localhost", "::1"]
    elif is_loopback(host):
        names = [host, "127.0.0.1", "localhost", "::1"]
    else:
        names = [host]
    out: list[str] = []
    for nm in names:
        if nm and nm not in out:
            out.append(nm)
    return out


def _netloc(name: str, port: int) -> str:
    return f"[{name}]:{port}" if ":" in name else f"{name}:{port}"


class Access:
    """The served addresses of both ports, and the token (None: no token asked)."""

    def __init__(self, host: str, ports: list[int], token: str | None = None):
        self.host = host
        self.ports = list(ports)
        self.names = local_addresses(host)
        self.token = token
        self.hosts = {_netloc(nm, p).lower() for nm in self.names for p in self.ports}
        self.origins = {f"http://{h}" for h in self.hosts}

    @classmethod
    def for_host(cls, host: str, ports: list[int], token: str | None = None) -> Access:
        """Loopback: no token unless one is given; any other host: the given token or a new random one."""
        if token is None and not is_loopback(host):
            token = secrets.token_urlsafe(18)
        return cls(host, ports, token)

    def url(self, port: int, path: str = "/") -> str:
        return f"http://{_netloc(self.names[0], port)}{path}"

    # ------------------------------------------------------------------ checks
    def refusal(self, method: str, headers: dict[str, str], query: str = "", path: str = "") -> tuple[int, str] | None:
        """(status, reason) when a request must be refused, else None.  ``headers``: lower-case names."""
        why = self.page_refusal(headers.get("host", ""))
        if why is not None:
            return 400, why
        if method.upper() == "OPTIONS":  # a CORS preflight never carries the token; it changes nothing
            return None
        if method.upper() not in SAFE_METHODS or path.startswith(EXPENSIVE):
            why = self.cross_site(headers)
            if why:
                return 403, why
        if self.token is not None and not self.has_token(headers, query):
            return 401, "this server asks for its token (printed at start): Authorization: Bearer <token>"
        return None

    def _origin_ok(self, origin: str, headers: dict[str, str]) -> bool:
        """One of the served origins; with a token also the origin the request itself names in Host (a page served
        by this server under a name not enumerated at start; a rebinding page cannot have the token)."""
        o = origin.lower()
        return o in self.origins or (self.token is not None and o == f"http://{headers.get('host', '').lower()}")

    def cross_site(self, headers: dict[str, str]) -> str | None:
        origin = headers.get("origin")
        if origin is not None and not self._origin_ok(origin, headers):
            return f"cross-site request refused (Origin {origin!r})"
        if headers.get("sec-fetch-site") == "cross-site":
            return "cross-site request refused (Sec-Fetch-Site: cross-site)"
        return None

    def has_token(self, headers: dict[str, str], query: str = "") -> bool:
        if self.token is None:
            return True
        given = []
        auth = headers.get("authorization", "")
        if auth.lower().startswith("bearer "):
            given.append(auth[7:].strip())
        given += parse_qs(query).get("token", [])
        cookie = SimpleCookie()
        try:
            cookie.load(headers.get("cookie", ""))
        except Exception:  # a malformed cookie header is no token
            pass
        if COOKIE in cookie:
            given.append(cookie[COOKIE].value)
        return any(hmac.compare_digest(g.encode(), self.token.encode()) for g in given)

    def foxglove_refusal(self, headers: dict[str, str], query: str = "") -> tuple[int, str] | None:
        """(status, reason) when a handshake on the Foxglove bridge's port must be refused (app/live/foxglove/bridge.py),
        else None.  The viewer's rules, but the Foxglove web app's origin is accepted and a client without an
        Origin (the Foxglove desktop app, scripts) passes as on the API; the token also as ``?token=``."""
        if self.token is None and headers.get("host", "").lower() not in self.hosts:
            return 400, f"Host {headers.get('host', '')!r} is not one this server serves (DNS rebinding?)"
        origin = headers.get("origin")
        if origin is not None and origin.lower() not in FOXGLOVE_ORIGINS and not self._origin_ok(origin, headers):
            return 403, f"cross-site connection refused (Origin {origin!r})"
        if not self.has_token(headers, query):
            return 401, "this server asks for its token (printed at start): ws://host:port/?token=<token>"
        return None

    def page_refusal(self, host: str) -> str | None:
        """Why a request with this Host header must be refused (DNS rebinding), else None: every port checks it
        (the API here, the viewer's page in app/live/view/client_page.py).  With a token, any name may be used."""
        if self.token is None and host.lower() not in self.hosts:
            return f"Host {host!r} is not one this server serves (DNS rebinding?)"
        return None

    def websocket_refusal(self, headers: dict[str, str]) -> str | None:
        """Why the viewer's websocket handshake must be refused (None: accept)."""
        if self.token is None and headers.get("host", "").lower() not in self.hosts:
            return f"Host {headers.get('host', '')!r} not served"
        origin = headers.get("origin")
        if origin is None or not self._origin_ok(origin, headers):  # browsers always send one on a websocket
            return f"Origin {origin!r} not allowed"
        if not self.has_token(headers):
            return "no token"
        return None


class AccessGuard:
    """ASGI middleware: :class:`app.live.api.access.Access` checks on every request, and a body limit answered with
    413 before the body is read (or as soon as a body without Content-Length passes the limit)."""

    def __init__(self, app, access: Access, limit: int = MAX_BODY):
        self.app = app
        self.access = access
        self.limit = limit

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope["headers"]}
        query = scope.get("query_string", b"").decode("latin-1")
        bad = self.access.refusal(scope["method"], headers, query, scope.get("path", ""))
        length = headers.get("content-length")
        if bad is None and length is not None:
            if not length.isdigit():
                bad = (400, "Content-Length is not a number")
            elif int(length) > self.limit:
                bad = (413, f"request body of {length} bytes refused: the limit is {self.limit} bytes")
        if bad is None and length is None and scope["method"] in ("POST", "PUT", "PATCH"):
            body, more, size = [], True, 0
            while more:
                msg = await receive()
                if msg["type"] == "http.disconnect":
                    return
                chunk = msg.get("body", b"")
                size += len(chunk)
                if size > self.limit:
                    bad = (413, f"request body over the limit of {self.limit} bytes refused")
                    break
                body.append(chunk)
                more = msg.get("more_body", False)
            if bad is None:
                data = b"".join(body)
                sent = False

                async def replay():
                    nonlocal sent
                    if not sent:
                        sent = True
                        return {"type": "http.request", "body": data, "more_body": False}
                    return await receive()

                return await self.app(scope, replay, send)
        if bad is not None:
            status, why = bad
            return await JSONResponse({"detail": why}, status_code=status)(scope, receive, send)
        return await self.app(scope, receive, send)
