"""Knowing which published tasks are still somewhere, and republishing the ones that are not
(docs/architecture.md, "Service").

A task acknowledged late is redelivered by Redis only after the visibility timeout (about
21 minutes, above the longest stage limit) when the whole worker that held it died. To
recover promptly, every publish is registered, every running task beats, and every worker
watches:

- `publish` registers the message in the hash `fmgrasp:<queue>:pending` (task id → stage
  and keyword arguments) before sending it; the task removes it when it ends, succeeded or
  failed;
- a running task refreshes `fmgrasp:<queue>:alive:<id>` every HEARTBEAT_S seconds, with a
  TTL_S expiry, from a thread of the process that runs it;
- every worker's main process scans the pending hash every SCAN_S seconds; a task that is
  neither alive nor waiting in the queue in two scans running was lost with a worker (its
  message sits in a dead worker's unacknowledged set) and is republished under the same
  id. A republished task that already finished returns its stored result at once, so a
  second copy costs nothing.

Nothing here holds a lock across processes longer than a claim of one republish.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from contextlib import contextmanager
from typing import Callable, Iterator

log = logging.getLogger(__name__)

VERSION = 1
HEARTBEAT_S = 3.0
TTL_S = 10.0
SCAN_S = 8.0


def _prefix(queue: str) -> str:
    return f"fmgrasp:{queue}"


def client_for(broker_url: str | None):
    """A redis client of the broker, or None for a broker that is not Redis."""
    if not broker_url or not broker_url.startswith(("redis://", "rediss://")):
        return None
    import redis

    return redis.Redis.from_url(broker_url, socket_connect_timeout=5, socket_timeout=10)


def register(client, queue: str, task_id: str, stage: str, kwargs: dict) -> None:
    client.hset(f"{_prefix(queue)}:pending", task_id,
                json.dumps({"stage": stage, "kwargs": kwargs, "published": time.time()}))


def done(client, queue: str, task_id: str) -> None:
    client.hdel(f"{_prefix(queue)}:pending", task_id)
    client.delete(f"{_prefix(queue)}:alive:{task_id}")


@contextmanager
def heartbeat(client, queue: str, task_id: str) -> Iterator[None]:
    """While the block runs, keep the task's alive key fresh from a thread; remove the
    task from the pending set when it ends (however it ends)."""
    key = f"{_prefix(queue)}:alive:{task_id}"
    stop = threading.Event()

    def beat():
        while not stop.is_set():
            try:
                client.set(key, "1", ex=int(TTL_S))
            except Exception as e:  # noqa: BLE001 - a missed beat only risks a harmless duplicate
                log.warning("heartbeat of task %s: %s", task_id, e)
            stop.wait(HEARTBEAT_S)

    thread = threading.Thread(target=beat, name=f"heartbeat-{task_id[:8]}", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(timeout=HEARTBEAT_S + 1)
        try:
            done(client, queue, task_id)
        except Exception as e:  # noqa: BLE001
            log.warning("task %s: could not clear its pending entry: %s", task_id, e)


def any_known(client, queue: str, task_ids) -> bool:
    """Whether any of the tasks is registered as pending, alive, or waiting in the queue:
    one round trip for the registrations, and the queue read once for all of them."""
    ids = list(task_ids)
    if not ids:
        return False
    p = _prefix(queue)
    pipe = client.pipeline()
    pipe.hmget(f"{p}:pending", ids)
    for task_id in ids:
        pipe.exists(f"{p}:alive:{task_id}")
    pending, *alive = pipe.execute()
    if any(v is not None for v in pending) or any(alive):
        return True
    return not queued_ids(client, queue).isdisjoint(ids)


def running(client, queue: str, task_ids) -> set[str]:
    """Those of `task_ids` whose heartbeat is live (a worker process runs them now)."""
    ids = list(task_ids)
    if not ids:
        return set()
    p = _prefix(queue)
    pipe = client.pipeline()  # one round trip for all
    for task_id in ids:
        pipe.exists(f"{p}:alive:{task_id}")
    return {task_id for task_id, alive in zip(ids, pipe.execute()) if alive}


def queued_ids(client, queue: str) -> set[str]:
    """Task ids of the messages waiting in the queue (every priority sub-queue)."""
    ids = set()
    for name in [queue, *(f"{queue}\x06\x16{p}" for p in range(1, 10))]:
        for raw in client.lrange(name, 0, -1):
            try:
                ids.add(json.loads(raw)["headers"]["id"])
            except (ValueError, KeyError, TypeError):
                continue
    return ids


class Monitor:
    """Scans the pending set and republishes lost tasks (`republish(stage, kwargs, task_id)`);
    `finished(task_id)` says whether the result backend already has the task's final state."""

    def __init__(self, client, queue: str, republish: Callable[[str, dict, str], None],
                 finished: Callable[[str], bool] = lambda task_id: False):
        self.client, self.queue, self.republish, self.finished = client, queue, republish, finished
        self._suspects: set[str] = set()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def scan(self) -> list[str]:
        """One look; returns the task ids republished."""
        p = _prefix(self.queue)
        pending = self.client.hgetall(f"{p}:pending")
        if not pending:
            self._suspects = set()
            return []
        waiting = queued_ids(self.client, self.queue)
        now, suspects, republished = time.time(), set(), []
        for raw_id, raw in pending.items():
            task_id = raw_id.decode() if isinstance(raw_id, bytes) else raw_id
            entry = json.loads(raw)
            if task_id in waiting or now - entry["published"] < TTL_S or self.client.exists(f"{p}:alive:{task_id}"):
                continue
            if self.finished(task_id):  # it ended (e.g. killed by its hard time limit): nothing to redo
                done(self.client, self.queue, task_id)
                continue
            suspects.add(task_id)
            if task_id in self._suspects and self.client.set(f"{p}:claim:{task_id}", "1", nx=True, ex=int(TTL_S)):
                log.warning("task %s (%s) was lost with a worker; republishing it", task_id, entry["stage"])
                self.client.hset(f"{p}:pending", task_id, json.dumps({**entry, "published": now}))
                self.republish(entry["stage"], entry["kwargs"], task_id)
                republished.append(task_id)
        self._suspects = suspects - set(republished)
        return republished

    def start(self) -> None:
        def loop():
            while not self._stop.wait(SCAN_S):
                try:
                    self.scan()
                except Exception as e:  # noqa: BLE001 - a broker outage: the next scan tries again
                    log.warning("recovery scan: %s", e)

        self._thread = threading.Thread(target=loop, name="fmgrasp-recovery", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
