"""No Docker engine runs here: check what can be checked without one."""

from pathlib import Path

import yaml

from service.cli import parser

DOCKER = Path(__file__).resolve().parents[1] / "docker"


def test_compose_names_the_services_and_shares_the_blob_volume():
    compose = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    services = compose["services"]
    assert set(services) == {"api", "worker", "redis", "postgres"}
    for name in ("api", "worker"):
        env = services[name]["environment"]
        assert env["SALIENCE_REDIS_URL"].startswith("redis://redis:")
        assert env["SALIENCE_DATABASE_URL"].startswith("postgresql://")
        assert "blobs:/data" in services[name]["volumes"]
    assert "blobs" in compose["volumes"]


def test_entrypoints_are_the_cli_the_tests_run():
    compose = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    p = parser()
    for name in ("api", "worker"):
        args = p.parse_args(compose["services"][name]["command"])
        assert args.command in ("serve", "worker")
    assert p.parse_args(compose["services"]["api"]["command"]).workers == 0


def test_dockerfile_is_slim_and_non_root():
    text = (DOCKER / "Dockerfile").read_text()
    assert "python:3.11-slim" in text
    assert "\nUSER salience" in text
    assert 'ENTRYPOINT ["salience"]' in text
