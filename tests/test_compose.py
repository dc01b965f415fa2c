"""docker-compose.yml and the Dockerfile run commands that exist (no Docker daemon here)."""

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


def test_dockerfile_entrypoint_is_the_cli():
    text = (ROOT / "Dockerfile").read_text()
    assert 'ENTRYPOINT ["fmgrasp"]' in text
    assert "libusb-1.0-0" in text  # Open3D's runtime dependency, as in .ci/run
    assert "python:3.11" in text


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


def test_workers_share_redis_and_one_artifact_volume():
    doc = _compose()
    services = doc["services"]
    for name in ("worker", "cli"):
        env = services[name]["environment"]
        assert env["FMGRASP_BROKER_URL"].startswith("redis://redis:6379")
        assert env["FMGRASP_HOME"] == "/data"
        assert "fmgrasp-data:/data" in services[name]["volumes"]
        assert "redis" in services[name]["depends_on"]
    assert "fmgrasp-data" in doc["volumes"]
    assert services["redis"]["image"].startswith("redis:")
    assert services["worker"]["deploy"]["replicas"] >= 1
    assert "cli" in services["cli"]["profiles"]
