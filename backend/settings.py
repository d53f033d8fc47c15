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
