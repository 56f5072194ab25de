"""Service settings, from the environment (prefix ``DUALARM_``) or their embedded defaults."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="DUALARM_", extra="ignore")

    data_dir: Path = Field(default=Path("./data"), description="where the database and artifacts live")
    database_url: str | None = Field(default=None, description="default: SQLite file dualarm.db in data_dir")
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=1, le=65535)
    workers: int = Field(default=1, ge=0, description="embedded worker processes started by `dualarm serve`")
    api_processes: int = Field(default=1, ge=1, le=64, description="uvicorn processes serving the API (one per core for many clients)")
    api_threads: int = Field(default=16, ge=1, le=256,
                             description="threads per API process running request handlers; its database pool keeps as many connections")
    viser_port: int = Field(default=8080, ge=0, le=65535, description="the live 3D replay server's port; 0: none")
    artifacts_dir: Path | None = Field(default=None, description="default: artifacts/ in data_dir")
    lease_s: float = Field(default=60.0, gt=0, description="a running job's lease; a worker renews it every heartbeat_s")
    heartbeat_s: float = Field(default=5.0, gt=0)
    poll_s: float = Field(default=2.0, gt=0, description="an idle worker's wait between claims")
    retry_backoff_s: float = Field(default=30.0, ge=0, description="wait before a failed job's retry, doubled per attempt")
    torch_threads: int = Field(default=1, ge=1, description="torch threads per job process")
    device: str = Field(default="auto", pattern="^(auto|cpu|cuda)$")
    api_token: str = Field(default="", description="when set, writes (and reads with read_requires_token) need it as a Bearer token")
    read_requires_token: bool = False
    max_sweep_runs: int = Field(default=200, ge=1, description="the largest grid POST /api/sweeps accepts")

    @property
    def resolved_database_url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'dualarm.db').resolve()}"

    @property
    def resolved_artifacts_dir(self) -> Path:
        return (self.artifacts_dir or self.data_dir / "artifacts").resolve()


def get_settings() -> Settings:
    """Read the settings now (not at import time: tests and subprocesses set the environment first)."""
    return Settings()
