"""Debian's chromium under Playwright, and an app served by uvicorn on loopback, for the
browser tests. Playwright cannot download a browser here: it drives /usr/bin/chromium with the
flags this machine needs (a closed network refuses Chromium's background connections)."""

from __future__ import annotations

import asyncio
import re
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]  # fmt: skip


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


@contextmanager
def chromium(profile: Path) -> Iterator[Any]:
    """A headless Chromium with a fresh profile; fails (not skips) when it is not installed."""
    if not CHROMIUM.exists():
        pytest.fail(
            "/usr/bin/chromium is missing: ./dev test installs it (apt-get install chromium)"
        )
    from playwright.sync_api import expect, sync_playwright

    # Assertions wait up to 20 s (Playwright's default is 5): a single-page app such as
    # Prefect's UI can take longer than that to render on a loaded 2-core machine.
    expect.set_options(timeout=20_000)
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch_persistent_context(
            str(profile), executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS,
            viewport={"width": 1400, "height": 1000},
        )  # fmt: skip
        try:
            yield browser
        finally:
            browser.close()


@contextmanager
def open_page(browser: Any, url: str, *, timeout_ms: float | None = None) -> Iterator[Any]:
    """A new page of `browser` at `url`, closed afterwards whatever the test does;
    `timeout_ms` shortens Playwright's waits for actions (30 s by default)."""
    page = browser.new_page()
    if timeout_ms is not None:
        page.set_default_timeout(timeout_ms)
    try:
        page.goto(url)
        yield page
    finally:
        page.close()


@contextmanager
def serve_app(app: Any) -> Iterator[str]:
    """Serve an ASGI app with uvicorn on a free loopback port, in a thread; its base URL."""
    import uvicorn

    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, name="uvicorn", daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            pytest.fail("uvicorn did not start")
        time.sleep(0.05)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(10)


class Held:
    """An ASGI app in front of another that logs every request's path and query, and holds
    the answers to paths matching a pattern until `release()`: a slow server on demand (a
    loaded machine, a far object store), so a test can see the page while a picture loads."""

    def __init__(self, app: Any) -> None:
        self.app = app
        self.log: list[str] = []
        self._held: re.Pattern[str] | None = None
        self._released = threading.Event()

    def hold(self, pattern: str) -> None:
        self._held = re.compile(pattern)
        self._released.clear()

    def release(self) -> None:
        self._released.set()

    def requests(self, pattern: str) -> list[str]:
        return [entry for entry in list(self.log) if re.search(pattern, entry)]

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] == "http":
            query = scope.get("query_string", b"").decode()
            entry = scope["path"] + (f"?{query}" if query else "")
            self.log.append(entry)
            if self._held is not None and self._held.search(entry):
                deadline = time.monotonic() + 30
                while not self._released.is_set() and time.monotonic() < deadline:
                    await asyncio.sleep(0.02)
        await self.app(scope, receive, send)
