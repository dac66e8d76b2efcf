"""optuna-dashboard over a storage, with the artifact store attached.

optuna-dashboard has no authentication and has write endpoints (notes, user attributes): it is
bound to 127.0.0.1 unless the user asks otherwise, and any other host gets a warning.
"""

from __future__ import annotations

import ipaddress
import logging
from typing import Any

from ..storage import ARTIFACTS_ATTR, artifact_store, open_storage, redact, resolve_artifact_location

__all__ = ["is_loopback", "serve_dashboard"]

log = logging.getLogger(__name__)


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def serve_dashboard(storage_url: str | None = None, *, host: str = "127.0.0.1", port: int = 8080,
                    artifacts: str | None = None) -> None:
    """Serve optuna-dashboard until interrupted (blocks)."""
    from optuna_dashboard import run_server

    storage = open_storage(storage_url, heartbeat=False, create=False)
    location = artifacts or _artifact_location(storage, storage_url)
    if not is_loopback(host):
        log.warning("optuna-dashboard has no authentication and can write notes and attributes: anyone who "
                    "reaches %s:%d can read and change the studies", host, port)
    logging.getLogger("acpstudy.progress").info(  # the CLI shows it at its default verbosity
        "optuna-dashboard for %s at http://%s:%d/ (artifacts: %s)", redact(storage_url or "sqlite:///acpstudy.db"),
        host, port, location)
    run_server(storage, host=host, port=port, artifact_store=artifact_store(location))


def _artifact_location(storage: Any, storage_url: str | None) -> str:
    """The artifact folder the studies recorded at creation, else the default beside the storage
    (either found from any working directory)."""
    for study in storage.get_all_studies():
        location = study.user_attrs.get(ARTIFACTS_ATTR)
        if location:
            return resolve_artifact_location(str(location), storage_url)
    return resolve_artifact_location(None, storage_url)
