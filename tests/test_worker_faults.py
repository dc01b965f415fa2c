"""The service under faults, against a real Redis and real workers (issue-sized limits)."""

import json
import subprocess

import pytest

from conftest import FMGRASP

pytestmark = pytest.mark.redis

JOB = ["segments", "pliers", "--perception", "groundtruth", "--vertices", "0", "--json"]


def _redis(url: str):
    import redis

    return redis.Redis.from_url(url)


def test_unreadable_messages_are_dead_lettered_and_the_worker_keeps_serving(worker, redis_url):
    env, log = worker
    client = _redis(redis_url)
    envelope = {"headers": {"task": "fmgrasp.segment", "id": "bad-1"}, "content-type": "application/json",
                "content-encoding": "utf-8",
                "properties": {"body_encoding": "base64", "delivery_tag": "t1",
                               "delivery_info": {"exchange": "", "routing_key": "fmgrasp"}}}
    poison = [b"hello", b"[1, 2]", json.dumps({**envelope, "body": "%%% not base64"}),
              json.dumps({**envelope, "body": "bm90IGpzb24="})]  # base64 of "not json"
    for item in poison:
        client.lpush("fmgrasp", item)
    # a task message whose arguments are wrong: that task fails, nothing else
    client.lpush("fmgrasp", json.dumps({**envelope, "headers": {"task": "fmgrasp.segment", "id": "bad-2",
                                                                  "argsrepr": "", "kwargsrepr": ""},
                                        "body": "W1tdLCB7InBhcmFtcyI6IHsiY2x1c3RlcnMiOiAtMX19LCB7fV0="}))
    out = subprocess.run([FMGRASP, *JOB], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr + log.read_text()[-3000:]
    assert json.loads(out.stdout)["outputs"]["segment"]["summary"]["n_vertices"] > 0
    text = log.read_text()
    assert text.count("dropped an unreadable message") == 3 and "Can't decode message body" in text
    assert client.llen("fmgrasp.dead") == 3
