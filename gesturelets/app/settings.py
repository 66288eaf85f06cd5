"""Service settings, from environment variables prefixed ``GESTURE_`` (pydantic-settings).

Everything has an embedded default, so ``gesturelets serve`` runs on a fresh machine:
SQLite and files under ``GESTURE_DATA_DIR``, the shipped pose model, the shipped gesture model.
Lists (``GESTURE_CORS_ORIGINS``, ``GESTURE_IMPORT_ROOTS``) take JSON or comma-separated values.
"""
from __future__ import annotations

import ipaddress
import os
from pathlib import Path
from typing import Annotated, Any

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from gesturelets.app.errors import UserError

LOOPBACK_NAMES = {"localhost", "ip6-localhost", "ip6-loopback"}
#: a token shorter than this is refused: a guessable token on a robot's network is no token
MIN_TOKEN_LENGTH = 16


def _default_data_dir() -> Path:
    base = os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share"
    return Path(base) / "gesturelets"


def is_loopback(host: str) -> bool:
    if host.lower() in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def _split_list(v: Any) -> Any:
    if isinstance(v, str):
        s = v.strip()
        if not s:
            return []
        if s.startswith("["):
            import json
            return json.loads(s)
        return [p.strip() for p in s.split(",") if p.strip()]
    return v


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="GESTURE_", extra="ignore")

    data_dir: Path = Field(default_factory=_default_data_dir,
                           description="SQLite database and files (clips/, models/)")
    api_token: str | None = Field(default=None, description="Bearer token for mutating endpoints and WebSockets")
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=0, le=65535)
    max_upload_bytes: int = Field(default=512 * 1024 * 1024, gt=0, description="largest accepted upload")
    cors_origins: Annotated[list[str], NoDecode] = Field(default_factory=list)
    pose_model: str = Field(default="movenet", description="pose model for clip extraction and live streams")
    gesture_model: str | None = Field(
        default=None, description="the gesture model to activate: a shipped model's name (research, synthetic; "
                                  "activated at every start) or a model folder (installed and activated on "
                                  "first run); default: the default shipped model on first run")
    import_roots: Annotated[list[Path], NoDecode] = Field(
        default_factory=list,
        description="server folders that POST /api/datasets/import may read (plus DATA_DIR/import)")
    max_jobs: int = Field(default=1, ge=1, description="jobs running at once per lane (extraction/import, and "
                                                        "training/evaluation), each in its own worker process")
    job_cancel_grace_s: float = Field(default=5.0, gt=0)
    max_skeleton_upload_frames: int = Field(default=200_000, gt=0)
    ws_max_message_bytes: int = Field(default=8 * 1024 * 1024, gt=0)
    max_json_bytes: int = Field(default=1024 * 1024, gt=0, description="largest JSON request body (413 above it)")
    allowed_hosts: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="Host header names the server answers to (DNS rebinding); default: "
                                          "the loopback names for a loopback bind, any for another bind")
    metrics_public: bool = Field(default=False, description="serve /metrics without the token")
    media_link_ttl_s: float = Field(default=3600.0, gt=0, le=7 * 24 * 3600,
                                    description="how long a signed video link stays valid")
    auth_free_failures: int = Field(default=5, ge=1, description="wrong tokens a client may send before it "
                                                                 "has to wait (429, doubling up to 60 s)")
    ws_auth_timeout_s: float = Field(default=10.0, gt=0, description="time a WebSocket has to send its auth "
                                                                     "message")
    header_timeout_s: float = Field(default=10.0, gt=0, description="time a client has to send a request's "
                                                                    "headers (408 and closed after it)")
    max_people_per_frame: int = Field(default=16, ge=1, le=1000,
                                      description="people a skeletons message may carry")
    # the same default as streaming.frames.MAX_FRAME_PIXELS
    max_frame_pixels: int = Field(default=4096 * 4096, gt=0,
                                  description="largest image (width x height) a stream frame may declare")
    source_roots: Annotated[list[Path], NoDecode] = Field(
        default_factory=list, description="server folders file sources may read (plus DATA_DIR/media)")
    source_networks: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="hosts, addresses or networks (CIDR) URL sources may connect to; "
                                          "empty: any")
    source_open_timeout_s: float = Field(default=10.0, gt=0, description="time a source has to open and to "
                                                                         "deliver each frame")
    import_memory_bytes: int = Field(default=1024 ** 3, gt=0, description="memory a model import's worker "
                                                                          "process may take")
    stream_workers: int | None = Field(
        default=None, ge=1, le=256,
        description="pose workers for live streams: frames of that many streams run at once (default: the CPU "
                    "cores); while frames wait for a worker, the pose sessions get the cores divided among "
                    "them as intra-op threads")

    @field_validator("cors_origins", "import_roots", "allowed_hosts", "source_roots", "source_networks",
                     mode="before")
    @classmethod
    def _lists(cls, v: Any) -> Any:
        return _split_list(v)

    @field_validator("api_token", mode="before")
    @classmethod
    def _empty_token(cls, v: Any) -> Any:
        return None if isinstance(v, str) and not v.strip() else v

    @property
    def auth_required(self) -> bool:
        return self.api_token is not None

    @property
    def import_dirs(self) -> list[Path]:
        return [self.data_dir / "import", *self.import_roots]

    @property
    def source_dirs(self) -> list[Path]:
        return [self.data_dir / "media", *self.source_roots]

    @property
    def host_allow_list(self) -> set[str] | None:
        """Lower-case host names a request's Host header may name; None: any."""
        if self.allowed_hosts:
            return None if "*" in self.allowed_hosts else {h.lower().strip("[]") for h in self.allowed_hosts}
        if is_loopback(self.host):
            return {"127.0.0.1", "::1", *LOOPBACK_NAMES, self.host.lower().strip("[]")}
        return None

    def check_binding(self) -> None:
        """Loopback binding may run without a token; any other binding refuses to start without one. A
        token must be long enough not to be guessed."""
        if not is_loopback(self.host) and not self.api_token:
            raise UserError(
                f"refusing to listen on {self.host} without a token: set GESTURE_API_TOKEN (clients then send "
                f"'Authorization: Bearer TOKEN'), or bind to 127.0.0.1")
        if self.api_token is not None and len(self.api_token) < MIN_TOKEN_LENGTH:
            raise UserError(
                f"GESTURE_API_TOKEN is {len(self.api_token)} characters; use at least {MIN_TOKEN_LENGTH} (e.g. "
                f"python3 -c 'import secrets; print(secrets.token_urlsafe(24))')")
