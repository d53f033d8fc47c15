"""One settings object, read from REFPATH_* environment variables (and a .env file)."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="REFPATH_", env_file=".env", extra="ignore")

    data_dir: Path = Field(default=Path("refpath-data"), description="Root of the dataset store and artifacts")
    database_url: str | None = Field(default=None, description="SQLAlchemy URL; default: SQLite in data_dir")
    scheduler: str | None = Field(default=None, description="Dask scheduler address; default: a LocalCluster")
    n_workers: int = Field(default=2, description="LocalCluster worker processes")
    secret_key: str | None = Field(default=None, description="Session signing key; default: generated once in data_dir")
    host: str = "127.0.0.1"
    port: int = 8000
    cookie_secure: bool = Field(default=False, description="Set Secure on the session cookie (serving behind HTTPS)")

    # --- limits (every refusal names the limit, its value and the variable that sets it) ---
    max_upload_bytes: int = Field(default=200 * 1024 * 1024, ge=1,
                                  description="Largest submission upload body (413 above it)")
    max_request_bytes: int = Field(default=2 * 1024 * 1024, ge=1,
                                   description="Largest body of any other request (413 above it)")
    request_timeout_s: float = Field(default=30.0, gt=0,
                                     description="A request not answered by then gets 503 (long work belongs in jobs)")
    upload_timeout_s: float = Field(default=300.0, gt=0,
                                    description="The same for submission uploads (which include the transfer)")
    submission_quota_per_day: int = Field(default=20, ge=0,
                                          description="Submissions per user and dataset in any 24 h (429 above it)")
    login_max_failures: int = Field(default=5, ge=1,
                                    description="Failed logins per username and per client address in the window")
    login_window_s: float = Field(default=60.0, gt=0, description="The login rate limit's window")
    auth_cache_s: float = Field(default=5.0, ge=0, description="How long an API process trusts a looked-up "
                                "token or session: a revocation in another process takes effect within it (0: off)")
    gc_freeze: bool = Field(default=True, description="`refpath serve`: freeze the objects of start-up out of the "
                            "garbage collector's full collections (shorter pauses under load)")
    score_process: bool = Field(default=True, description="`refpath serve`: score small submissions in a process "
                                "beside each API process, so that scoring does not hold up its requests")
    server_timing: bool = Field(default=False, description="Send Server-Timing (app time per request; benchmarks)")

    @property
    def datasets_dir(self) -> Path:
        return self.data_dir / "datasets"

    @property
    def artifacts_dir(self) -> Path:
        return self.data_dir / "artifacts"

    @property
    def effective_database_url(self) -> str:
        return self.database_url or f"sqlite:///{(self.data_dir / 'refpath.db').resolve()}"


@lru_cache
def get_settings() -> Settings:
    return Settings()
