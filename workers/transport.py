"""The Redis transport, hardened against messages it cannot read (docs/architecture.md, "Service").

Kombu's Redis channel decodes each message it pops from a queue inside its event loop;
one item that is not a JSON envelope (`redis-cli lpush fmgrasp hello`, a JSON list, an
envelope whose body is not base64) raises there and kills the worker process, and every
later job waits on a queue nobody serves. This channel checks every item before it is
delivered: one it cannot read is logged and moved to a dead-letter list
(`<queue>.dead`, for an operator to inspect) and the worker keeps serving. Messages that
are well-formed envelopes but carry a bad task (unknown name, wrong arguments) are left
to Celery, which fails that task and goes on.
"""

from __future__ import annotations

import base64
import binascii
import json
import logging

from kombu.transport import redis as kombu_redis
from kombu.utils.encoding import bytes_to_str

log = logging.getLogger(__name__)

DEAD_SUFFIX = ".dead"


def checked_envelope(raw: bytes | str) -> tuple[dict | None, str]:
    """(the envelope, "") when `raw` is a message kombu can deliver, else (None, why)."""
    text = bytes_to_str(raw)
    try:
        envelope = json.loads(text)
    except (ValueError, TypeError) as e:
        return None, f"not JSON ({e})"
    if not isinstance(envelope, dict):
        return None, f"a JSON {type(envelope).__name__}, not an envelope object"
    properties = envelope.get("properties")
    if not isinstance(properties, dict) or not isinstance(envelope.get("headers", {}), dict):
        return None, "an envelope without properties or headers"
    body = envelope.get("body")
    if not isinstance(body, str):
        return None, "an envelope without a text body"
    if properties.get("body_encoding") == "base64":
        try:
            base64.b64decode(body, validate=True)
        except (binascii.Error, ValueError) as e:
            return None, f"a body that is not base64 ({e})"
    if not isinstance(properties.get("delivery_info", {}), dict):
        return None, "an envelope with malformed delivery info"
    return envelope, ""


class Channel(kombu_redis.Channel):
    def _brpop_read(self, **options):
        try:
            try:
                dest__item = self.client.parse_response(self.client.connection, "BRPOP", **options)
            except self.connection_errors:
                # a ConnectionError: disconnect so the next iteration reconnects
                self.client.connection.disconnect()
                raise
            if not dest__item:
                raise kombu_redis.Empty()
            dest, item = dest__item
            dest = bytes_to_str(dest).rsplit(self.sep, 1)[0]
            self._queue_cycle.rotate(dest)
            envelope, why = checked_envelope(item)
            if envelope is None:
                self._dead_letter(dest, item, why)
                return True
            self.connection._deliver(envelope, dest)
            return True
        finally:
            self._in_poll = None
            flush = getattr(self, "_flush_brpop_reauth", None)
            if flush is not None:
                flush()

    def _dead_letter(self, queue: str, item, why: str) -> None:
        preview = bytes_to_str(item)[:120]
        log.error("dropped an unreadable message from queue %s (%s): %r; kept in %s%s",
                  queue, why, preview, queue, DEAD_SUFFIX)
        try:
            with self.conn_or_acquire() as client:
                client.lpush(f"{queue}{DEAD_SUFFIX}", item)
        except Exception as e:  # noqa: BLE001 - the message is dropped either way; say so
            log.error("could not keep the unreadable message in %s%s: %s", queue, DEAD_SUFFIX, e)


class Transport(kombu_redis.Transport):
    Channel = Channel
