"""The docker/ files: compose describes a head and a scalable worker with token auth; the entrypoint
passes commands through with token authentication on. (Building the image needs a Docker daemon.)"""

from __future__ import annotations

import subprocess
import sys

import yaml

from tests.conftest import ROOT

DOCKER = ROOT / "docker"


def test_compose_has_a_token_authenticated_head_and_worker_on_a_private_network() -> None:
    compose = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    services = compose["services"]
    assert set(services) == {"head", "worker"}
    assert services["head"]["command"] == ["head"] and services["worker"]["command"] == ["worker"]
    for s in services.values():
        assert s["environment"]["RAY_AUTH_MODE"] == "token"
        assert s["secrets"] == ["ray_token"] and "ports" not in s
    assert compose["networks"]["ray"]["internal"] is True
    assert "torch==2.13.0" in (DOCKER / "Dockerfile").read_text()


def test_entrypoint_runs_other_commands_as_given_with_token_auth_on() -> None:
    code = "import os; print(os.environ['RAY_AUTH_MODE'])"
    out = subprocess.run(
        ["sh", str(DOCKER / "entrypoint.sh"), sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "token"
