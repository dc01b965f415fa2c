"""The Celery app (docs/architecture.md, "Service").

With no broker configured the app runs tasks in-process (`task_always_eager`): the
embedded default, so every command works on a laptop with nothing else running. With
`FMGRASP_BROKER_URL` (or the CLI's `--broker`) tasks go to workers started by
`fmgrasp worker`.
"""

from __future__ import annotations

from celery import Celery
from celery.signals import worker_process_init

from workers.settings import Settings, load_settings

app = Celery("fmgrasp", include=["workers.tasks"])


def limits() -> dict[str, tuple[int, int]]:
    """(soft, hard) time limits per stage, from the stage declarations."""
    from workers.stages import STAGES

    return {name: stage.limits for name, stage in STAGES.items()}


def visibility_timeout() -> int:
    """Redis redelivers an unacknowledged task after the visibility timeout. It must
    exceed the longest hard time limit, or a task still running is handed to a second
    worker; and it should not exceed it by much, since it is also how long a hard-killed
    worker's task waits before another worker gets it."""
    return max(hard for _, hard in limits().values()) + 300


def configure(settings: Settings | None = None) -> Celery:
    """(Re)configure the module's app from settings (the environment by default)."""
    s = settings or load_settings()
    timeout = visibility_timeout()
    app.conf.update(
        broker_url=s.broker_url or "memory://",
        # redis:// brokers through the channel that survives unreadable messages
        broker_transport="workers.transport:Transport" if (s.broker_url or "").startswith("redis://") else None,
        result_backend=s.result_backend or ("cache+memory://" if s.eager else None),
        task_always_eager=s.eager,
        task_default_queue=s.queue,
        task_eager_propagates=True,
        task_store_eager_result=False,
        # JSON only: nothing that crosses the broker can execute code when decoded.
        task_serializer="json",
        result_serializer="json",
        accept_content=["json"],
        result_accept_content=["json"],
        # A task is acknowledged when it has finished, so a killed worker's task is
        # redelivered; the cache makes the retry cheap (docs/architecture.md, "Service").
        task_acks_late=True,
        task_reject_on_worker_lost=True,
        worker_prefetch_multiplier=1,
        task_track_started=True,
        broker_transport_options={"visibility_timeout": timeout},
        result_backend_transport_options={"visibility_timeout": timeout},
        broker_connection_retry_on_startup=True,
        result_expires=7 * 24 * 3600,
        worker_hijack_root_logger=False,
    )
    # Celery builds the result backend and the broker pool on first use and keeps them:
    # drop them so a second configure() (a test switching modes) is really obeyed.
    app._backend_cache = None
    app._local.backend = None
    # The broker pool is kombu's process-wide one, and its producer pools hold it: close
    # and forget them all, or a second broker job in one process (`fmgrasp bench scale`)
    # publishes through a closed pool ("Acquire on closed pool").
    from kombu import pools

    pools.reset()
    app._pool = None
    if "amqp" in app.__dict__:
        app.amqp._producer_pool = None
    return app


@worker_process_init.connect
def _one_blas_thread(**_):
    # Prefork children inherit a BLAS already loaded by the parent; limit it again here.
    from workers.threads import mark_worker_process, one_thread

    one_thread()
    mark_worker_process()


def _configure_at_import() -> None:
    # A malformed FMGRASP_BROKER_URL must not stop the import (every command, `--help`
    # and `objects` included, imports this module): the app stays unconfigured, and the
    # command that needs the broker reports the URL (`cli.common.settings_for`: exit 2).
    from workers.settings import SetupError

    try:
        configure()
    except SetupError:
        pass


_configure_at_import()
