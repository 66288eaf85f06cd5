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
    gesture_model: Path | None = Field(
        default=None, description="model folder installed and activated on first run (default: the shipped one)")
    import_roots: Annotated[list[Path], NoDecode] = Field(
        default_factory=list,
        description="server folders that POST /api/datasets/import may read (plus DATA_DIR/import)")
    max_jobs: int = Field(default=1, ge=1, description="jobs running at once per lane (extraction/import, and "
                                                        "training/evaluation), each in its own worker process")
    job_cancel_grace_s: float = Field(default=5.0, gt=0)
    max_skeleton_upload_frames: int = Field(default=200_000, gt=0)
    ws_max_message_bytes: int = Field(default=8 * 1024 * 1024, gt=0)
    stream_workers: int | None = Field(
        default=None, ge=1, le=256,
        description="pose workers for live streams: frames of that many streams run at once (default: the CPU "
                    "cores); the pose sessions get the cores divided among them as intra-op threads")

    @field_validator("cors_origins", "import_roots", mode="before")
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

    def check_binding(self) -> None:
        """Loopback binding may run without a token; any other binding refuses to start without one."""
        if not is_loopback(self.host) and not self.api_token:
            raise UserError(
                f"refusing to listen on {self.host} without a token: set GESTURE_API_TOKEN (clients then send "
                f"'Authorization: Bearer TOKEN'), or bind to 127.0.0.1")
