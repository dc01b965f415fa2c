"""docker-compose.yml and the Dockerfile run commands that exist (no Docker daemon here)."""

import re
from pathlib import Path

import pytest
import typer
import yaml

from cli.main import app

ROOT = Path(__file__).resolve().parents[1]


def _compose():
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def _parse(argv):
    """Parse argv with the real CLI, down to the leaf command, without running it.

    Raises LookupError for a command that does not exist; the leaf's own parser raises
    for an option it does not take.
    """
    cmd, args, name = typer.main.get_command(app), list(argv), "fmgrasp"
    while hasattr(cmd, "commands"):  # a group (typer vendors click: no isinstance check)
        if not args:
            raise LookupError(f"{name} needs a subcommand")
        name, args = args[0], args[1:]
        if name not in cmd.commands:
            raise LookupError(f"no such command {name!r}")
        cmd = cmd.commands[name]
    return cmd, cmd.make_context(name, args)


def _dockerfile() -> list[list[str]]:
    """The Dockerfile's instructions as [INSTRUCTION, rest] (continuation lines joined)."""
    text = (ROOT / "Dockerfile").read_text().replace("\\\n", " ")
    return [line.split(None, 1) for line in text.splitlines() if line.strip() and not line.startswith("#")]


def test_the_image_installs_as_the_readme_does_and_runs_as_a_user():
    steps = _dockerfile()
    assert steps[0][1].startswith("python:3.11")
    ci_packages = re.search(r'APT_PACKAGES="([^"]+)"', (ROOT / ".ci" / "run").read_text()).group(1).split()
    apt = " ".join(rest for cmd, rest in steps if cmd == "RUN" and "apt-get install" in rest)
    assert [p for p in ci_packages if p != "redis-server"] == [p for p in ci_packages if p in apt.split()]
    assert any(cmd == "RUN" and 'pip install --no-cache-dir ".[bench]"' in rest for cmd, rest in steps)
    users = [rest.strip() for cmd, rest in steps if cmd == "USER"]
    assert users and users[-1] not in ("root", "0")
    assert ["ENTRYPOINT", '["fmgrasp"]'] in steps
    copied = {rest.split()[0] for cmd, rest in steps if cmd == "COPY"}
    assert {"pipeline", "workers", "cli"} <= copied and "LICENSE" in " ".join(r for c, r in steps if c == "COPY")
    # the package metadata the image installs from
    import tomllib

    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert meta["license"] == "MIT" and "MIT License" in (ROOT / "LICENSE").read_text()
    assert "bench" in meta["optional-dependencies"]


def test_services_run_real_cli_commands():
    services = _compose()["services"]
    assert set(services) >= {"redis", "worker", "cli"}
    worker_cmd, ctx = _parse(services["worker"]["command"])
    assert worker_cmd.name == "worker" and ctx.params["concurrency"] == 1
    cli_cmd, _ = _parse(["segments", "teddy", "--deformation", "1"])
    assert cli_cmd.name == "segments"
    # a command that does not exist is caught by the same parser
    with pytest.raises(LookupError):
        _parse(["wrker"])
    with pytest.raises(Exception, match="no-such-option"):
        _parse(["worker", "--no-such-option"])


def test_workers_share_redis_and_one_bind_mounted_state_directory():
    doc = _compose()
    services = doc["services"]
    for name in ("worker", "cli"):
        env = services[name]["environment"]
        assert env["FMGRASP_BROKER_URL"].startswith("redis://redis:6379")
        assert env["FMGRASP_HOME"] == "/data"
        assert "./data:/data" in services[name]["volumes"]  # on the host: results outlive the containers
        assert "redis" in services[name]["depends_on"]
    assert services["redis"]["image"].startswith("redis:")
    assert "cli" in services["cli"]["profiles"]


def test_the_worker_scales_and_says_when_it_is_healthy():
    worker = _compose()["services"]["worker"]
    # --scale needs no fixed container name or host port
    assert "container_name" not in worker and "ports" not in worker
    assert worker["deploy"]["replicas"] >= 1
    check = worker["healthcheck"]["test"]
    assert check[0] == "CMD-SHELL" and "inspect ping" in check[1] and "-A workers.app" in check[1]
    _, ctx = _parse(worker["command"])
    import workers.app

    assert workers.app.app.main == "fmgrasp"  # the app `celery -A workers.app` finds
    assert f"fmgrasp@" in check[1] and ctx.params["hostname"] is None  # the worker's default node name


def test_the_readme_prepares_the_bind_mounted_state_for_the_image_user():
    """A ./data that Docker creates is root's, and the image runs as its own user: the
    README's Docker commands must hand it over first, to the uid the Dockerfile gives."""
    uid = re.search(r"useradd[^&]*--uid (\d+)", (ROOT / "Dockerfile").read_text()).group(1)
    readme = (ROOT / "README.md").read_text()
    block = re.search(r"```bash\n(mkdir -p data[^\n]*\n)docker compose up", readme)
    assert block and f"chown {uid} data" in block.group(1)
    assert any(v == "./data:/data" for v in _compose()["x-fmgrasp"]["volumes"])
