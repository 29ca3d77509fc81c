"""Starting the console: the bind rule, the configuration from the settings, and uvicorn."""

from __future__ import annotations

import ipaddress
import logging
import tempfile
from pathlib import Path

from sqlalchemy.orm import Session, sessionmaker

from raiden_platform.errors import ConfigError
from raiden_platform.settings import Settings
from raiden_platform.storage.configured import store_for
from raiden_platform.web import DEFAULT_HOST
from raiden_platform.web.app import create_app
from raiden_platform.web.config import WebConfig
from raiden_platform.web.guard import Guard
from raiden_platform.web.prefect_links import ui_base_url
from raiden_platform.web.processed import ProcessedFiles

logger = logging.getLogger(__name__)

MIN_TOKEN_CHARS = 16


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name: it may resolve to anything


def check_bind(host: str, token: str | None) -> None:
    """Loopback needs nothing; any other address needs a token, or the console refuses."""
    if is_loopback(host):
        return
    if not token:
        raise ConfigError(
            f"raiden web will not listen on {host} without a token: set RAIDEN_WEB_TOKEN "
            f"(at least {MIN_TOKEN_CHARS} characters), or keep the default {DEFAULT_HOST}"
        )
    if len(token) < MIN_TOKEN_CHARS:
        raise ConfigError(
            f"RAIDEN_WEB_TOKEN is too short: use at least {MIN_TOKEN_CHARS} characters"
        )


def build_app(settings: Settings, sessions: sessionmaker[Session], cache_dir: Path) -> Guard:
    token = settings.web_token.get_secret_value() if settings.web_token else None
    config = WebConfig(
        sessions=sessions,
        files=ProcessedFiles(settings.data_dir, lambda: store_for(settings), cache_dir),
        reviewer=settings.reviewer,
        token=token,
        prefect_ui_url=ui_base_url(),
    )
    return create_app(config)


def serve(settings: Settings, sessions: sessionmaker[Session], host: str, port: int) -> None:
    """Run the console until interrupted."""
    import uvicorn

    token = settings.web_token.get_secret_value() if settings.web_token else None
    check_bind(host, token)
    with tempfile.TemporaryDirectory(prefix="raiden-web-") as cache:
        app = build_app(settings, sessions, Path(cache))
        uvicorn.run(app, host=host, port=port, log_level="warning", server_header=False,
                    access_log=False)  # fmt: skip
