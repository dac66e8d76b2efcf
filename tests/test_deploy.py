"""The deployment files of docker/: compose file, env file, study config, Kubernetes manifests.

No Docker engine or Kubernetes cluster runs here. What stands in for them:

* ``docker-compose config -q`` (Debian's docker-compose, when on PATH) validates the compose file;
* the Kubernetes manifests are parsed and checked for the fields their objects need, and their
  acpstudy arguments against the compose commands;
* the compose file's own ``init``, ``worker`` and ``dashboard`` commands, read from the file, run
  as processes against the PostgreSQL server of ACPSTUDY_TEST_POSTGRES_URL: the study is created,
  3 workers finish it and the dashboard answers.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
import uuid
from pathlib import Path
from typing import Any

import optuna
import pytest
import yaml
from optuna.trial import TrialState

ROOT = Path(__file__).resolve().parents[1]
DOCKER = ROOT / "docker"
COMPOSE = DOCKER / "compose.yaml"
ENV_EXAMPLE = DOCKER / ".env.example"
K8S = DOCKER / "k8s"
URL = os.environ.get("ACPSTUDY_TEST_POSTGRES_URL")
DOCKER_COMPOSE = shutil.which("docker-compose")

needs_docker_compose = pytest.mark.skipif(
    DOCKER_COMPOSE is None,
    reason="docker-compose is not on PATH (Debian: apt-get install -y docker-compose): compose file not validated",
)


def _services() -> dict[str, Any]:
    return yaml.safe_load(COMPOSE.read_text())["services"]


def _env_example() -> dict[str, str]:
    out = {}
    for line in ENV_EXAMPLE.read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            name, _, value = line.partition("=")
            out[name.strip()] = value.strip()
    return out


def _manifests() -> list[tuple[str, dict[str, Any]]]:
    docs = []
    for path in sorted(K8S.glob("*.yaml")):
        docs += [(path.name, doc) for doc in yaml.safe_load_all(path.read_text()) if doc is not None]
    return docs


def _k8s(kind: str, name: str) -> dict[str, Any]:
    found = [doc for _, doc in _manifests() if doc["kind"] == kind and doc["metadata"]["name"] == name]
    assert len(found) == 1, f"one {kind} {name!r} in docker/k8s, found {len(found)}"
    return found[0]


def _flags(command: list[Any]) -> list[str]:
    return [str(a) for a in command if str(a).startswith("--")]


def _value(command: list[Any], flag: str) -> str:
    return str(command[command.index(flag) + 1])


def _substitute(command: list[Any], values: dict[str, str]) -> list[str]:
    """The command with the value after each flag of ``values`` replaced; nothing else changes."""
    out = [str(a) for a in command]
    for flag, value in values.items():
        assert flag in out, f"{flag} missing from {command}"
        out[out.index(flag) + 1] = value
    unresolved = [a for a in out if "${" in a]
    assert not unresolved, f"compose variables left in the command: {unresolved}"
    return out


# -- compose ---------------------------------------------------------------------------------


@needs_docker_compose
def test_compose_config_validates_with_the_env_example() -> None:
    assert DOCKER_COMPOSE is not None
    proc = subprocess.run([DOCKER_COMPOSE, "-f", str(COMPOSE), "--env-file", str(ENV_EXAMPLE), "config", "-q"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr


@needs_docker_compose
def test_compose_config_refuses_missing_credentials(tmp_path: Path) -> None:
    assert DOCKER_COMPOSE is not None
    empty = tmp_path / "empty.env"
    empty.write_text("")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("POSTGRES_", "ACPSTUDY_"))}
    proc = subprocess.run([DOCKER_COMPOSE, "-f", str(COMPOSE), "--env-file", str(empty), "config", "-q"],
                          capture_output=True, text=True, timeout=60, env=env)
    assert proc.returncode != 0
    assert "set POSTGRES_" in proc.stderr


def test_compose_file_keeps_credentials_out_and_the_dashboard_local() -> None:
    services = _services()
    assert {"postgres", "init", "worker", "dashboard"} <= set(services)
    pg = services["postgres"]
    for key in ("POSTGRES_USER", "POSTGRES_PASSWORD", "POSTGRES_DB"):
        assert re.fullmatch(rf"\$\{{{key}:\?[^}}]+\}}", pg["environment"][key]), pg["environment"][key]
    assert "healthcheck" in pg and any(v.endswith(":/var/lib/postgresql/data") for v in pg["volumes"])
    for name in ("init", "worker", "dashboard"):
        storage = _value(services[name]["command"], "--storage")
        assert storage.startswith("postgresql://${POSTGRES_USER:?") and "@postgres:5432/" in storage
        assert services[name]["depends_on"]["postgres"]["condition"] == "service_healthy"
        assert _value(services[name]["command"], "--artifacts") == "/artifacts"
        assert any(str(v).startswith("artifacts:/artifacts") for v in services[name]["volumes"])
    assert services["worker"]["depends_on"]["init"]["condition"] == "service_completed_successfully"
    assert "replicas" in services["worker"]["deploy"]
    assert all(str(p).startswith("127.0.0.1:") for p in services["dashboard"]["ports"])
    # every variable the compose file reads is documented in the env example
    used = set(re.findall(r"\$\{([A-Z_][A-Z0-9_]*)", COMPOSE.read_text()))
    assert used <= set(_env_example()), used - set(_env_example())


def test_study_yaml_is_a_valid_study_config() -> None:
    from acpstudy.cli import build_parser
    from acpstudy.study.cli import spec_from_args

    services = _services()
    assert any(str(v).endswith(":/config/study.yaml:ro") and str(v).startswith("./study.yaml")
               for v in services["init"]["volumes"])
    args = build_parser().parse_args(["study", "create", "--config", str(DOCKER / "study.yaml")])
    spec = spec_from_args(args)
    assert spec.task == "InvertedPendulum-v5" and spec.method == "acp"


# -- Kubernetes ------------------------------------------------------------------------------


def test_kubernetes_manifests_parse_with_the_fields_they_need() -> None:
    docs = _manifests()
    assert docs, "no manifests in docker/k8s"
    for name, doc in docs:
        assert {"apiVersion", "kind", "metadata", "spec"} <= set(doc), name
        assert doc["metadata"].get("name"), name
    assert "Secret" not in {doc["kind"] for _, doc in docs}  # created by kubectl, never committed
    jobs = {doc["metadata"]["name"]: doc for _, doc in docs if doc["kind"] == "Job"}
    assert {"acpstudy-study-create", "acpstudy-worker"} <= set(jobs)
    for name, job in jobs.items():
        assert job["apiVersion"] == "batch/v1", name
        pod = job["spec"]["template"]["spec"]
        assert pod["restartPolicy"] in {"Never", "OnFailure"}, name
        container = pod["containers"][0]
        assert container["image"] and (container.get("command") or container.get("args")), name
        assert isinstance(job["spec"]["backoffLimit"], int), name
    worker = jobs["acpstudy-worker"]["spec"]
    assert isinstance(worker["parallelism"], int) and worker["parallelism"] >= 2
    assert worker["completions"] == worker["parallelism"]
    # the volumes the pods claim exist; the shared artifact volume is ReadWriteMany
    claims = {doc["metadata"]["name"]: doc for _, doc in docs if doc["kind"] == "PersistentVolumeClaim"}
    for _, doc in docs:
        if doc["kind"] in {"Job", "Deployment"}:
            for volume in doc["spec"]["template"]["spec"].get("volumes", []):
                if "persistentVolumeClaim" in volume:
                    assert volume["persistentVolumeClaim"]["claimName"] in claims
    assert claims["acpstudy-artifacts"]["spec"]["accessModes"] == ["ReadWriteMany"]
    service = _k8s("Service", "postgres")
    assert service["spec"]["ports"][0]["port"] == 5432
    assert _k8s("StatefulSet", "postgres")["spec"]["template"]["spec"]["containers"][0]["envFrom"] == [
        {"secretRef": {"name": "acpstudy-postgres"}}]
    assert "kubectl create secret generic acpstudy-postgres" in (K8S / "postgres.yaml").read_text()
    assert "kubectl create configmap acpstudy-study" in (K8S / "study-create.yaml").read_text()


@pytest.mark.parametrize(("kind", "name", "service"), [
    ("Job", "acpstudy-study-create", "init"),
    ("Job", "acpstudy-worker", "worker"),
    ("Deployment", "acpstudy-dashboard", "dashboard"),
])
def test_kubernetes_commands_match_the_compose_commands(kind: str, name: str, service: str) -> None:
    compose = _services()[service]["command"]
    container = _k8s(kind, name)["spec"]["template"]["spec"]["containers"][0]
    assert "command" not in container  # the image's entry point, `acpstudy`, as in compose
    args = [str(a) for a in container["args"]]
    subcommand = [a for a in compose if not str(a).startswith("-")][:2 if compose[0] == "study" else 1]
    assert args[: len(subcommand)] == subcommand
    assert _flags(args) == _flags(compose)
    assert _value(args, "--artifacts") == _value(compose, "--artifacts")
    assert _value(args, "--storage") == "postgresql://$(POSTGRES_USER):$(POSTGRES_PASSWORD)@postgres:5432/$(POSTGRES_DB)"
    assert container["envFrom"] == [{"secretRef": {"name": "acpstudy-postgres"}}]
    mounts = {m["mountPath"] for m in container["volumeMounts"]}
    assert "/artifacts" in mounts


# -- the compose commands, run for real ------------------------------------------------------

QUICK_CONFIG = (
    "task: InvertedPendulum-v5\nmethod: ap\nseeds: 1\nbudget: 1024\n"
    "fix: {n_exp: 300, bc.epochs: 20, eval.every: 256, eval.episodes: 5, ppo.n_steps: 32, ppo.batch_size: 32,"
    " ppo.n_epochs: 5, ppo.gamma: 0.999, ppo.gae_lambda: 0.9, ppo.clip_range: 0.4, ppo.ent_coef: 0.0,"
    " ppo.vf_coef: 0.2, ppo.max_grad_norm: 0.3, bc.learning_rate: 0.001, bc.batch_size: 64}\n"
    "range: {ppo.learning_rate: [0.0001, 0.0003]}\n"
)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _get(url: str) -> tuple[int, str]:
    try:
        with urllib.request.urlopen(url, timeout=5) as response:
            return response.status, response.read().decode()
    except (urllib.error.URLError, ConnectionError, TimeoutError):
        return 0, ""


@pytest.fixture
def study_name():
    name = f"test-deploy-{uuid.uuid4().hex[:10]}"
    yield name
    if URL is not None:
        with contextlib.suppress(KeyError):
            optuna.delete_study(study_name=name, storage=URL)


@pytest.mark.slow
@pytest.mark.postgres
@pytest.mark.skipif(URL is None, reason="ACPSTUDY_TEST_POSTGRES_URL is not set: no PostgreSQL server to test against")
def test_compose_commands_finish_a_study_on_postgresql(study_name: str, tmp_path: Path, cache_dir: Path,
                                                       ip_expert) -> None:
    assert URL is not None
    services = _services()
    artifacts = str(tmp_path / "artifacts")
    config = tmp_path / "study.yaml"
    config.write_text(QUICK_CONFIG)
    port = _free_port()
    # the image sets ACPSTUDY_CACHE=/cache and ACPSTUDY_TORCH_THREADS=1; the session cache holds the expert
    env = {**os.environ, "ACPSTUDY_CACHE": str(cache_dir), "ACPSTUDY_TORCH_THREADS": "1", "OMP_NUM_THREADS": "1"}
    common = {"--storage": URL, "--artifacts": artifacts}
    init = _substitute(services["init"]["command"], {**common, "--study": study_name, "--config": str(config)})
    worker = _substitute(services["worker"]["command"], {**common, "--study": study_name, "--n-trials": "3"})
    # in the container the dashboard binds 0.0.0.0 (published on the host's 127.0.0.1 only); here
    # there is no container network in between, so it binds the loopback interface itself
    dashboard = _substitute(services["dashboard"]["command"], {**common, "--host": "127.0.0.1", "--port": str(port)})
    assert worker[:1] == ["worker"] and dashboard[:1] == ["dashboard"] and init[:2] == ["study", "create"]

    def acpstudy(args: list[str], log: str) -> subprocess.Popen[str]:
        with open(tmp_path / log, "w") as out:  # the child keeps its own copy of the descriptor
            return subprocess.Popen([sys.executable, "-m", "acpstudy", *args], stdout=out,
                                    stderr=subprocess.STDOUT, text=True, env=env)

    created = acpstudy(init, "init.log")
    assert created.wait(timeout=120) == 0, (tmp_path / "init.log").read_text()
    procs: list[subprocess.Popen[str]] = []
    try:
        procs.append(acpstudy(dashboard, "dashboard.log"))
        procs += [acpstudy(worker, f"worker-{i}.log") for i in range(3)]
        codes = [p.wait(timeout=300) for p in procs[1:]]
        logs = {i: (tmp_path / f"worker-{i}.log").read_text() for i in range(3)}
        assert codes == [0, 0, 0], logs
        study = optuna.load_study(study_name=study_name, storage=URL)
        states = [t.state for t in study.trials]
        assert states.count(TrialState.COMPLETE) == 3, states
        assert TrialState.RUNNING not in states

        deadline = time.monotonic() + 60
        status, body = _get(f"http://127.0.0.1:{port}/api/studies")
        while status != 200 and time.monotonic() < deadline and procs[0].poll() is None:
            time.sleep(0.5)
            status, body = _get(f"http://127.0.0.1:{port}/api/studies")
        assert status == 200, (tmp_path / "dashboard.log").read_text()
        names = [s["study_name"] for s in json.loads(body)["study_summaries"]]
        assert study_name in names
        assert _get(f"http://127.0.0.1:{port}/dashboard")[0] == 200
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
