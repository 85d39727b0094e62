"""Server settings: one object, read from ``ARMLAB_*`` environment variables.

Built once, in ``armlab serve`` (:func:`server.cli.run_serve`) or by the
caller of :func:`server.app.create_app`; each component gets only its part.
Nested parts use ``__``: ``ARMLAB_LOOP__PRIORITY=80``.
"""

from __future__ import annotations

import math
import secrets
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class LoopSettings(BaseModel):
    """How the control-loop process runs."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    realtime: bool = Field(True, description="ask for SCHED_FIFO (falls back to the best available)")
    priority: int = Field(50, ge=1, le=99, description="SCHED_FIFO priority")
    cpu: int | None = Field(None, ge=0, description="pin the loop process to this CPU (None: no pinning)")
    spin_us: float = Field(200.0, ge=0, le=5000, description="busy-wait this long before each deadline")
    watchdog_ms: float = Field(10.0, gt=0, le=1000,
                               description="driver-timeout after this long without fresh data, ms (whole cycles, at "
                                           "least 2); the default's budget is in docs/server.md")
    watchdog_cycles: int | None = Field(None, ge=1, le=10000,
                                        description="the watchdog in cycles instead (overrides watchdog_ms)")
    limit_margin: float = Field(0.01, ge=0, description="rad or m beyond the soft joint limits before a limit stop")
    ring_seconds: float = Field(32.0, ge=1, le=600, description="telemetry kept in shared memory, s")
    max_experiments: int = Field(2, ge=1, le=16, description="experiments running at the same time")
    start_timeout_s: float = Field(20.0, gt=0, description="wait this long for a loop process to open its driver")


    def watchdog_for(self, period_s: float) -> int:
        """Stale cycles in a row before ``driver-timeout`` at sample period ``period_s`` (s).

        ``watchdog_ms`` rounded up to whole cycles, never fewer than 2 (one-cycle-old data is not stale,
        so a single late frame must not end a run); ``watchdog_cycles`` when it is set.
        """
        if self.watchdog_cycles is not None:
            return self.watchdog_cycles
        return max(2, math.ceil(self.watchdog_ms * 1e-3 / period_s - 1e-9))


class StreamSettings(BaseModel):
    """Telemetry over WebSocket."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    interval_ms: float = Field(20.0, ge=5, le=33, description="one message per client this often (>= 30 msg/s)")
    queue_messages: int = Field(16, ge=1, le=1000, description="per-client backlog before messages are dropped")
    send_buffer_kb: int | None = Field(256, ge=4, le=65536,
                                       description="kernel send buffer per connection (None: the OS's autotuning, "
                                                   "up to megabytes, i.e. seconds of lag before a slow client drops)")


class Settings(BaseSettings):
    """Everything ``armlab serve`` can be told (environment variables ``ARMLAB_*``)."""

    model_config = SettingsConfigDict(env_prefix="ARMLAB_", env_nested_delimiter="__", extra="forbid")

    host: str = Field("127.0.0.1", description="bind address (loopback by default)")
    port: int = Field(8000, ge=0, le=65535)
    data_dir: Path = Field(Path("var"), description="sessions database and other state")
    database_url: str | None = Field(None, description="SQLAlchemy URL (None: SQLite file data_dir/armlab.db)")
    operator_token: str | None = Field(None, min_length=8, description="may move rigs (None: generated at start-up)")
    viewer_token: str | None = Field(None, min_length=8, description="may read (None: generated at start-up)")
    viser_port: int = Field(8080, ge=0, le=65535, description="internal port of the 3D view (loopback only)")
    estop_port: int = Field(0, ge=0, le=65535,
                            description="port of the dedicated E-stop endpoint (its own process, not the event loop; "
                                        "0: any free port, announced in GET /api/status as estop_endpoint)")
    estop_origins: list[str] = Field(default_factory=list,
                                     description="browser origins allowed to call the E-stop endpoint besides "
                                                 "the dashboard's own (any host on this server's port)")
    frontend_dir: Path | None = Field(None, description="static dashboard (None: the repository's frontend/)")
    rig_files: list[Path] = Field(default_factory=list, description="extra rig TOML files besides the built-in rigs")
    record_sessions: bool = Field(True, description="record every experiment as a session")
    worker_nice: int = Field(10, ge=0, le=19,
                             description="niceness of the worker processes that run analyses, identifications "
                                         "and imports (the web process and the control loop keep the CPU)")
    lag_window_s: float = Field(60.0, ge=1, le=3600,
                                description="event-loop lag kept for GET /api/status (web.loop_lag_*), s")
    loop: LoopSettings = LoopSettings()
    stream: StreamSettings = StreamSettings()


def with_tokens(settings: Settings) -> tuple[Settings, bool]:
    """The settings with both tokens set (generated where missing) and whether any was generated."""
    missing = {k: secrets.token_urlsafe(24) for k in ("operator_token", "viewer_token")
               if getattr(settings, k) is None}
    if not missing:
        return settings, False
    return settings.model_copy(update=missing), True
