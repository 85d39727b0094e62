"""``GET /api/status`` names the caller's role (issue 16: the dashboard disables what a viewer may not do)."""

from __future__ import annotations

from srvhelp import OP, VI


def test_status_names_the_role(client):
    assert client.get("/api/status", headers=OP).json()["role"] == "operator"
    assert client.get("/api/status", headers=VI).json()["role"] == "viewer"
    assert client.get("/api/status").status_code == 401
