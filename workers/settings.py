"""Where the service keeps its state and which broker it talks to (docs/architecture.md, "Store", "Service").

All of it comes from the environment, read when asked (not at import), so a test or a
CLI flag can change it:

- FMGRASP_HOME            store root (default `./.fmgrasp`): artifacts/, recordings/, jobs/
- FMGRASP_BROKER_URL      Celery broker; unset = embedded (in-process, eager) mode
- FMGRASP_RESULT_BACKEND  Celery result backend (default: the broker URL for redis)
- FMGRASP_QUEUE           the queue jobs go to and workers read (default `fmgrasp`)
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Settings:
    home: Path
    broker_url: str | None
    result_backend: str | None
    queue: str = "fmgrasp"

    @property
    def artifacts_dir(self) -> Path:
        return self.home / "artifacts"

    @property
    def recordings_dir(self) -> Path:
        return self.home / "recordings"

    @property
    def jobs_dir(self) -> Path:
        return self.home / "jobs"

    @property
    def eager(self) -> bool:
        return not self.broker_url


def load_settings(broker: str | None = None) -> Settings:
    """Settings from the environment; `broker` (the CLI's --broker) overrides
    FMGRASP_BROKER_URL, and then FMGRASP_RESULT_BACKEND only applies if it is that same
    broker's. A redis:// broker is its own result backend unless one is given."""
    env_broker = os.environ.get("FMGRASP_BROKER_URL") or None
    backend = os.environ.get("FMGRASP_RESULT_BACKEND") or None
    if broker and broker != env_broker:
        backend = None  # the environment's backend belongs to the environment's broker
    broker = broker or env_broker
    if backend is None and broker and broker.startswith(("redis://", "rediss://")):
        backend = broker
    home = Path(os.environ.get("FMGRASP_HOME") or ".fmgrasp").expanduser().absolute()
    queue = os.environ.get("FMGRASP_QUEUE") or "fmgrasp"
    return Settings(home=home, broker_url=broker, result_backend=backend, queue=queue)
