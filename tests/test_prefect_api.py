"""Asking whether the Prefect API is there, before any Prefect client is started: one line when
nothing answers, a bounded wait (said once) for a server that is still starting."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, HTTPServer

import pytest

from raiden_platform import prefect_api
from raiden_platform.errors import PrefectUnavailableError


def closed_port() -> int:
    """A loopback port nothing listens on (a server not started yet, or a wrong port)."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class _Health(BaseHTTPRequestHandler):
    def do_GET(self) -> None:
        self.send_response(200 if self.path == "/api/health" else 404)
        self.end_headers()
        self.wfile.write(b"true")

    def log_message(self, *args: object) -> None:
        pass


@pytest.fixture
def late_server() -> Iterator[str]:
    """An API that starts answering about a second after it is asked for."""
    port = closed_port()
    servers: list[HTTPServer] = []

    def start() -> None:
        time.sleep(1.0)
        server = HTTPServer(("127.0.0.1", port), _Health)
        servers.append(server)
        server.serve_forever(poll_interval=0.1)

    threading.Thread(target=start, daemon=True).start()
    yield f"http://127.0.0.1:{port}/api"
    for server in servers:
        server.shutdown()
        server.server_close()


def test_nothing_listening_is_one_line_that_says_what_to_do() -> None:
    url = f"http://127.0.0.1:{closed_port()}/api"
    with pytest.raises(PrefectUnavailableError) as raised:
        prefect_api.wait_until_up(url, 0)
    message = str(raised.value)
    assert "\n" not in message
    assert url in message and "connection refused" in message
    assert "prefect server start" in message and "PREFECT_API_URL" in message


def test_a_server_that_is_starting_is_waited_for(late_server: str) -> None:
    said: list[str] = []
    prefect_api.wait_until_up(late_server, 60, on_wait=said.append, poll_s=0.1)
    assert len(said) == 1 and said[0].startswith("waiting up to 60 s for the Prefect API at")
    assert prefect_api.problem(late_server) is None


def test_the_wait_is_bounded() -> None:
    said: list[str] = []
    url = f"http://127.0.0.1:{closed_port()}/api"
    with pytest.raises(PrefectUnavailableError, match=r"does not answer after 0\.5 s"):
        prefect_api.wait_until_up(url, 0.5, on_wait=said.append, poll_s=0.1)
    assert len(said) == 1
