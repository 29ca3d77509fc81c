"""What stands in front of every request: size limits, the access token, CSRF tokens for
state changes, and the security headers of every response.

- Oversized paths, query strings and parameters are refused before any handler runs.
- Without a token, only requests addressed to a loopback name are answered.
- With a token (RAIDEN_WEB_TOKEN), a request needs it: `Authorization: Bearer <token>`, or
  the cookie set when the console is first opened as `/?token=<token>`.
- A state change is a POST whose form carries a token derived (HMAC) from a random cookie
  (double submit), from a page of the same origin.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any
from urllib.parse import parse_qsl, urlencode

from starlette.responses import HTMLResponse, RedirectResponse

from raiden_platform.errors import UserError

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

MAX_PATH_BYTES = 512
MAX_QUERY_BYTES = 2048
MAX_PARAMS = 32
MAX_VALUE_CHARS = 512
MAX_BODY_BYTES = 64 * 1024
TOKEN_COOKIE = "raiden_token"
CSRF_COOKIE = "raiden_csrf"
CSRF_FIELD = "csrf"

SECURITY_HEADERS = [
    (b"content-security-policy",
     b"default-src 'self'; img-src 'self' data:; script-src 'self'; style-src 'self'; "
     b"frame-ancestors 'none'; form-action 'self'; base-uri 'none'"),
    (b"x-content-type-options", b"nosniff"),
    (b"x-frame-options", b"DENY"),
    (b"referrer-policy", b"same-origin"),
]  # fmt: skip


def _refuse(status: int, message: str) -> HTMLResponse:
    from markupsafe import escape

    return HTMLResponse(
        f"<!doctype html><title>refused</title><h1>{status}</h1><p>{escape(message)}</p>",
        status_code=status,
    )


def query_problem(scope: Scope) -> tuple[int, str] | None:
    """Why a request's path or query string is refused, or None."""
    path = scope.get("raw_path") or scope.get("path", "").encode()
    if len(path) > MAX_PATH_BYTES:
        return 414, f"the path is longer than {MAX_PATH_BYTES} bytes"
    query: bytes = scope.get("query_string", b"")
    if len(query) > MAX_QUERY_BYTES:
        return 414, f"the query string is longer than {MAX_QUERY_BYTES} bytes"
    try:
        params = parse_qsl(query.decode("utf-8", "strict"), keep_blank_values=True)
    except UnicodeDecodeError:
        return 400, "the query string is not UTF-8"
    if len(params) > MAX_PARAMS:
        return 400, f"more than {MAX_PARAMS} query parameters"
    for name, value in params:
        if len(name) > 32 or len(value) > MAX_VALUE_CHARS:
            return 400, f"query parameter {name[:32]!r} is longer than {MAX_VALUE_CHARS} characters"
    return None


class Guard:
    """The ASGI middleware around the console."""

    def __init__(self, app: ASGIApp, token: str | None) -> None:
        self.app = app
        self.token = token or None
        self._token_cookie = hashlib.sha256(self.token.encode()).hexdigest() if self.token else ""

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                message["headers"] = [*message.get("headers", []), *SECURITY_HEADERS]
            await send(message)

        problem = query_problem(scope)
        if problem is None and self.token is None and not _loopback_host(scope):
            # Without a token the console only answers to loopback names, so a page that
            # rebinds its own name to 127.0.0.1 (DNS rebinding) cannot read it.
            problem = (421, "this console answers only to 127.0.0.1, localhost or [::1]")
        if problem is not None:
            await _refuse(*problem)(scope, receive, send_with_headers)
            return
        if self.token is not None and not self._authorised(scope):
            response = self._login(scope)
            await response(scope, receive, send_with_headers)
            return
        await self.app(scope, receive, send_with_headers)

    def _authorised(self, scope: Scope) -> bool:
        headers = {k.decode("latin-1"): v.decode("latin-1") for k, v in scope["headers"]}
        bearer = headers.get("authorization", "")
        assert self.token is not None
        if bearer.startswith("Bearer ") and hmac.compare_digest(bearer[7:], self.token):
            return True
        return hmac.compare_digest(_cookie(headers, TOKEN_COOKIE), self._token_cookie)

    def _login(self, scope: Scope) -> HTMLResponse | RedirectResponse:
        """`?token=` with the right token sets the cookie and drops the token from the URL."""
        params = parse_qsl(scope.get("query_string", b"").decode(), keep_blank_values=True)
        given = dict(params).get("token", "")
        assert self.token is not None
        if given and hmac.compare_digest(given, self.token) and scope["method"] == "GET":
            rest = urlencode([(k, v) for k, v in params if k != "token"])
            response = RedirectResponse(scope["path"] + (f"?{rest}" if rest else ""), 303)
            response.set_cookie(TOKEN_COOKIE, self._token_cookie, httponly=True,
                                samesite="strict")  # fmt: skip
            return response
        return _refuse(
            401,
            "this console needs its token: open the address `raiden web` printed (it ends in "
            "?token=...), or send Authorization: Bearer",
        )


def _loopback_host(scope: Scope) -> bool:
    host = next((v.decode("latin-1") for k, v in scope["headers"] if k == b"host"), "")
    name = host.rsplit("]", 1)[0].lstrip("[") if host.startswith("[") else host.split(":")[0]
    return name in ("localhost", "::1") or name.startswith("127.")


def _cookie(headers: dict[str, str], name: str) -> str:
    for part in headers.get("cookie", "").split(";"):
        key, _, value = part.strip().partition("=")
        if key == name:
            return value
    return ""


class Csrf:
    """Double-submit CSRF tokens: a random cookie, and in each form its HMAC under a secret
    that lives as long as the process."""

    def __init__(self, secret: bytes | None = None) -> None:
        self.secret = secret or secrets.token_bytes(32)

    def cookie_value(self, cookies: dict[str, str]) -> tuple[str, bool]:
        """The browser's CSRF cookie, or a new one (True: set it on the response)."""
        current = cookies.get(CSRF_COOKIE, "")
        if 20 <= len(current) <= 64 and current.replace("-", "").replace("_", "").isalnum():
            return current, False
        return secrets.token_urlsafe(24), True

    def form_token(self, cookie: str) -> str:
        return hmac.new(self.secret, cookie.encode(), hashlib.sha256).hexdigest()

    def check(self, cookies: dict[str, str], form: dict[str, str], headers: dict[str, str],
              own_origin: str) -> None:  # fmt: skip
        """UserError unless the form's token matches the cookie and the page was ours."""
        origin = headers.get("origin")
        if origin is not None and origin != own_origin:
            raise UserError(f"a form from {origin[:80]} may not change this console's data")
        cookie = cookies.get(CSRF_COOKIE, "")
        given = form.get(CSRF_FIELD, "")
        if not cookie or not given or not hmac.compare_digest(given, self.form_token(cookie)):
            raise UserError(
                "the form's security token is missing or old: reload the page and try again"
            )


async def read_form(receive_body: Callable[[], Any], content_type: str) -> dict[str, str]:
    """An urlencoded form body, at most MAX_BODY_BYTES; the last value of a repeated field."""
    if content_type.split(";")[0].strip() != "application/x-www-form-urlencoded":
        raise UserError("a review is sent as an HTML form (application/x-www-form-urlencoded)")
    body = b""
    async for chunk in receive_body():
        body += chunk
        if len(body) > MAX_BODY_BYTES:
            raise UserError(f"the form is larger than {MAX_BODY_BYTES // 1024} KiB")
    try:
        return dict(parse_qsl(body.decode("utf-8", "strict"), keep_blank_values=True,
                              max_num_fields=MAX_PARAMS))  # fmt: skip
    except (UnicodeDecodeError, ValueError):
        raise UserError("the form is not valid UTF-8 or has too many fields") from None
