"""docker-compose.yml and the Dockerfile: structure checked here, ``docker compose config`` where it exists."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tomllib
from pathlib import Path

import pytest
import sqlalchemy as sa

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def compose() -> dict:
    yaml = pytest.importorskip("yaml")
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def test_server_and_postgres_with_a_volume(compose):
    db, server = compose["services"]["db"], compose["services"]["server"]
    assert db["image"].startswith("postgres:")
    vol = next(v for v in db["volumes"] if v.endswith(":/var/lib/postgresql/data"))
    assert vol.split(":")[0] in compose["volumes"]
    assert server["depends_on"]["db"]["condition"] == "service_healthy" and "healthcheck" in db
    assert server["build"] == "."
    url = sa.make_url(re.sub(r"\$\{ARMLAB_DB_PASSWORD:-([^}]*)\}", r"\1", server["environment"]["ARMLAB_DATABASE_URL"]))
    env = db["environment"]
    assert url.drivername == "postgresql+psycopg" and url.host == "db" and url.port == 5432
    assert (url.username, url.database) == (env["POSTGRES_USER"], env["POSTGRES_DB"])
    assert url.password == re.sub(r"\$\{ARMLAB_DB_PASSWORD:-([^}]*)\}", r"\1", env["POSTGRES_PASSWORD"])
    assert server["environment"]["ARMLAB_DATA_DIR"] == "/data"
    assert any(v.split(":")[1] == "/data" and v.split(":")[0] in compose["volumes"] for v in server["volumes"])
    assert all(p.startswith("127.0.0.1:") for p in server["ports"])      # loopback, as armlab serve


def test_dockerfile_serves_on_all_interfaces_and_copies_every_package():
    text = (ROOT / "Dockerfile").read_text()
    cmd = re.search(r"^CMD (\[.*\])$", text, re.M)
    assert cmd and cmd.group(1) == '["armlab", "serve", "--host", "0.0.0.0"]'
    copied = set(re.findall(r"^COPY (\S+) \S+$", text, re.M))
    include = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]["include"]
    assert {p.rstrip("*") for p in include} <= copied
    assert all((ROOT / p).exists() for p in copied), sorted(p for p in copied if not (ROOT / p).exists())


def test_docker_compose_config_validates():
    docker = shutil.which("docker")
    cmd = None
    if docker and subprocess.run([docker, "compose", "version"], capture_output=True).returncode == 0:
        cmd = [docker, "compose"]
    elif shutil.which("docker-compose"):
        cmd = [shutil.which("docker-compose")]
    if cmd is None:
        msg = ("no 'docker compose' plugin or docker-compose binary here: install it (apt-get install "
               "docker-compose) to validate the file; the structure is checked by the tests above")
        if os.environ.get("CI") == "true":
            pytest.fail(msg)
        pytest.skip(msg)
    r = subprocess.run([*cmd, "-f", str(ROOT / "docker-compose.yml"), "config", "--quiet"], capture_output=True,
                       text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
