"""Access control: an operator token moves rigs, a viewer token reads.

REST requests carry ``Authorization: Bearer <token>``. A WebSocket cannot set
headers in a browser, so WebSockets (``/ws/telemetry``, ``/ws/view3d`` and the
3D view's relay ``/viser``) authenticate with, in this order:

* ``Authorization: Bearer <token>`` on the handshake (non-browser clients);
* the ``armlab_token`` cookie — the dashboard's way. The page sets it from its
  token (``Api.setToken``; the server sets it too when the start-up URL
  ``/?token=…`` is opened, like Jupyter's), ``SameSite=Strict`` and the
  handshake's ``Origin`` must be this server, so another site cannot ride on it.
  Chosen over a first message or a ``Sec-WebSocket-Protocol`` token because the
  3D view's relay serves viser's own bundled client, which connects to the page's
  URL and speaks first: only a cookie reaches it without changing viser, and one
  mechanism for all three sockets keeps the dashboard simple;
* the ``token`` query parameter — deprecated, still accepted from older clients;
  the access log redacts it (:class:`RedactTokens`).

Missing or unknown token → 401; a viewer token on an operator route → 403.
Routes ask for the token before they look anything up, so an unknown id answers
401 like a known one. Tokens are compared in constant time.
"""

from __future__ import annotations

import logging
import re
import secrets
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, HTTPException, Request, WebSocket, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

COOKIE = "armlab_token"


@dataclass(frozen=True)
class Tokens:
    operator: str
    viewer: str

    def role(self, token: str | None) -> str | None:
        """``"operator"``, ``"viewer"`` or None for a token."""
        if not token:
            return None
        if secrets.compare_digest(token.encode(), self.operator.encode()):
            return "operator"
        if secrets.compare_digest(token.encode(), self.viewer.encode()):
            return "viewer"
        return None


@dataclass(frozen=True)
class Principal:
    role: str   # "operator" | "viewer"

    @property
    def is_operator(self) -> bool:
        return self.role == "operator"


_bearer = HTTPBearer(auto_error=False, description="operator or viewer token")


def _unauthorized(msg: str) -> HTTPException:
    return HTTPException(status.HTTP_401_UNAUTHORIZED, msg, headers={"WWW-Authenticate": "Bearer"})


def require_viewer(request: Request,
                   creds: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]) -> Principal:
    """Any valid token (operator or viewer)."""
    if creds is None:
        raise _unauthorized("missing token: send 'Authorization: Bearer <token>'")
    role = request.app.state.tokens.role(creds.credentials)
    if role is None:
        raise _unauthorized("invalid token")
    return Principal(role)


def require_operator(principal: Annotated[Principal, Depends(require_viewer)]) -> Principal:
    """The operator token: anything that moves a rig or changes gains."""
    if not principal.is_operator:
        raise HTTPException(status.HTTP_403_FORBIDDEN, "this needs the operator token; the viewer token only reads")
    return principal


Viewer = Annotated[Principal, Depends(require_viewer)]
Operator = Annotated[Principal, Depends(require_operator)]


def websocket_principal(ws: WebSocket) -> Principal | None:
    """The principal of a WebSocket: Authorization header, else the cookie (same origin), else ``?token=``."""
    tokens: Tokens = ws.app.state.tokens
    auth = ws.headers.get("authorization", "")
    if auth[:7].lower() == "bearer ":
        role = tokens.role(auth[7:].strip())
        return Principal(role) if role else None
    role = tokens.role(ws.cookies.get(COOKIE))
    if role is not None:   # a cookie rides along cross-site: require our own origin
        origin, host = ws.headers.get("origin"), ws.headers.get("host")
        if origin is not None and host is not None and origin.split("://", 1)[-1] != host:
            role = None
    if role is None:       # older clients: the token in the URL (redacted in the access log)
        role = tokens.role(ws.query_params.get("token"))
    return Principal(role) if role else None


_TOKEN_IN_URL = re.compile(r"((?:^|[?&;\s])[\w.-]*token=)[^&\s\"']*", re.IGNORECASE)


def redact(text: str) -> str:
    """``text`` with the value of every ``token=`` query parameter replaced by ``***``."""
    return _TOKEN_IN_URL.sub(r"\1***", text) if "token=" in text.lower() else text


class RedactTokens(logging.Filter):
    """Logging filter: no ``token=…`` of a URL reaches the log (uvicorn's access and WebSocket lines).

    uvicorn formats its lines from ``record.args`` (the request line is one of them), so the
    arguments and the message are both rewritten before any handler formats the record.
    """

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.msg, str):
            record.msg = redact(record.msg)
        if isinstance(record.args, tuple):
            record.args = tuple(redact(a) if isinstance(a, str) else a for a in record.args)
        elif isinstance(record.args, dict):
            record.args = {k: redact(v) if isinstance(v, str) else v for k, v in record.args.items()}
        return True


#: uvicorn's loggers that print request URLs: HTTP access lines, WebSocket handshakes
URL_LOGGERS = ("uvicorn.access", "uvicorn.error")


def install_redaction() -> None:
    """Put :class:`RedactTokens` on uvicorn's URL-printing loggers (idempotent; after uvicorn's logging set-up)."""
    for name in URL_LOGGERS:
        logger = logging.getLogger(name)
        if not any(isinstance(f, RedactTokens) for f in logger.filters):
            logger.addFilter(RedactTokens())
