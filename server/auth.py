"""Access control: an operator token moves rigs, a viewer token reads.

REST requests carry ``Authorization: Bearer <token>``. A WebSocket cannot set
headers in a browser, so ``/ws/telemetry`` also takes the token as the
``token`` query parameter or the ``armlab_token`` cookie (set when the page is
opened as ``/?token=…``, like Jupyter's start-up URL; ``SameSite=Strict`` so
another site cannot ride on it).

Missing or unknown token → 401; a viewer token on an operator route → 403.
Tokens are compared in constant time.
"""

from __future__ import annotations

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
    """The principal of a WebSocket (``token`` query parameter, else the cookie)."""
    tokens: Tokens = ws.app.state.tokens
    role = tokens.role(ws.query_params.get("token"))
    if role is None:
        cookie = ws.cookies.get(COOKIE)
        role = tokens.role(cookie)
        if role is not None:   # a cookie rides along cross-site: require our own origin
            origin, host = ws.headers.get("origin"), ws.headers.get("host")
            if origin is not None and host is not None and origin.split("://", 1)[-1] != host:
                return None
    return Principal(role) if role else None
