"""Where the service keeps its state and which broker it talks to (docs/architecture.md, "Store", "Service").

All of it comes from the environment, read when asked (not at import), so a test or a
CLI flag can change it:

- FMGRASP_HOME            store root (default `./.fmgrasp`): artifacts/, recordings/, jobs/
- FMGRASP_BROKER_URL      Celery broker; unset = embedded (in-process, eager) mode
- FMGRASP_RESULT_BACKEND  Celery result backend (default: the broker URL for redis)
- FMGRASP_QUEUE           the queue jobs go to and workers read (default `fmgrasp`)
- FMGRASP_STORE           the artifact store as an fsspec URL (s3://bucket/prefix,
                          file:///shared/dir, ...) that workers on several machines share;
                          unset = the local store under FMGRASP_HOME/artifacts
- FMGRASP_MATCH_THREADS   threads of one match (`workers.threads.match_threads`; default
                          1 in a worker, every allowed core in the embedded mode)
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from pipeline.errors import PipelineError


@dataclass(frozen=True)
class Settings:
    home: Path
    broker_url: str | None
    result_backend: str | None
    queue: str = "fmgrasp"
    store_url: str | None = None  # FMGRASP_STORE; None = LocalStore(artifacts_dir)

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


#: Broker URL schemes fmgrasp is tested with (Celery knows more; they are refused rather
#: than half-working: jobs need a result backend too).
BROKER_SCHEMES = ("redis", "rediss", "amqp", "amqps", "pyamqp", "memory")


class SetupError(PipelineError):
    """Broken setup: a malformed broker or store URL, an FMGRASP_HOME that cannot be used."""


def check_broker_url(url: str) -> str:
    from urllib.parse import urlparse

    try:
        parsed = urlparse(url)
        scheme, host = parsed.scheme, parsed.hostname
        parsed.port  # noqa: B018 - raises ValueError for a port that is not a number
    except ValueError as e:
        raise SetupError(f"malformed broker URL {url!r}: {e}") from None
    if scheme not in BROKER_SCHEMES:
        raise SetupError(f"malformed broker URL {url!r}: expected e.g. redis://HOST:6379/0 "
                         f"(schemes: {', '.join(BROKER_SCHEMES)})")
    if scheme != "memory" and not host:
        raise SetupError(f"malformed broker URL {url!r}: no host (e.g. redis://127.0.0.1:6379/0)")
    return url


def check_store_url(url: str) -> str:
    """FMGRASP_STORE as a URL whose protocol fsspec knows and can open here (s3:// needs
    s3fs installed, gcs:// gcsfs, ...): checked before a store is opened, so a typo is a
    message and exit 2, not a failure in the middle of a job. Nothing is contacted."""
    import fsspec
    from fsspec.core import split_protocol

    protocol, path = split_protocol(url)
    example = "e.g. file:///srv/fmgrasp-store or s3://bucket/fmgrasp"
    if not protocol:
        raise SetupError(f"FMGRASP_STORE {url!r} is not a URL: {example} (unset = the local store under FMGRASP_HOME)")
    if not path or not path.strip("/"):
        raise SetupError(f"FMGRASP_STORE {url!r} names no bucket or directory: {example}")
    try:
        fsspec.get_filesystem_class(protocol)
    except ValueError:
        raise SetupError(f"FMGRASP_STORE {url!r}: unknown protocol {protocol!r}; use file://, memory:// (one "
                         "process only), s3:// (pip install s3fs), gs:// (gcsfs), az:// (adlfs) or another "
                         "fsspec filesystem you can write to") from None
    except ImportError as e:
        raise SetupError(f"FMGRASP_STORE {url!r}: protocol {protocol!r} needs a package that is not "
                         f"installed: {e}") from None
    return url


def check_home(home: Path) -> Path:
    """FMGRASP_HOME as a directory this process can write, created if need be."""
    if home.exists() and not home.is_dir():
        raise SetupError(f"FMGRASP_HOME {home} is a file, not a directory")
    try:
        home.mkdir(parents=True, exist_ok=True)
        probe = home / f".write-test-{os.getpid()}"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise SetupError(f"FMGRASP_HOME {home} is not writable: {e.strerror or e}") from None
    return home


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
    if broker:
        check_broker_url(broker)
    home = Path(os.environ.get("FMGRASP_HOME") or ".fmgrasp").expanduser().absolute()
    queue = os.environ.get("FMGRASP_QUEUE") or "fmgrasp"
    # checked where a store is opened (artifacts.open_store), not here: settings are read
    # when workers.app is imported, where an error would be a traceback, not a message
    store_url = os.environ.get("FMGRASP_STORE") or None
    return Settings(home=home, broker_url=broker, result_backend=backend, queue=queue, store_url=store_url)
