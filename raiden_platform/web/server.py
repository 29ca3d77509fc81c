"""Starting the console: the bind rule, the configuration from the settings, and uvicorn."""

from __future__ import annotations

import errno
import ipaddress
import logging
import socket
import tempfile
from pathlib import Path

from sqlalchemy.orm import Session, sessionmaker

from raiden_platform.errors import ConfigError, UserError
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


def listen(host: str, port: int) -> socket.socket:
    """The console's listening socket, bound before anything says it is up: a port another
    program holds is a one-line error, not uvicorn's traceback after the address was shown."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
        sock.listen(128)
    except OSError as exc:
        sock.close()
        reason = "is in use (another raiden web?)" if exc.errno == errno.EADDRINUSE else (
            f"cannot be opened: {exc.strerror or exc}")  # fmt: skip
        raise UserError(f"port {port} on {host} {reason}: choose another with --port") from None
    return sock


def serve(settings: Settings, sessions: sessionmaker[Session], sock: socket.socket) -> None:
    """Run the console on the socket from `listen` until interrupted."""
    import uvicorn

    with sock, tempfile.TemporaryDirectory(prefix="raiden-web-") as cache:
        app = build_app(settings, sessions, Path(cache))
        config = uvicorn.Config(app, log_level="warning", server_header=False, access_log=False)
        uvicorn.Server(config).run(sockets=[sock])
