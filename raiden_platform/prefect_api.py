"""Is the Prefect API there? Asked before anything starts Prefect's own clients, whose failure
is a page of traceback (`raiden serve`, `raiden process`) or websocket warnings at exit
(`raiden record`). Plain HTTP on `<api>/health`; Prefect itself is not imported."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from raiden_platform.errors import PrefectUnavailableError

if TYPE_CHECKING:
    import httpx

START_HINT = "start it with `prefect server start` (or correct PREFECT_API_URL)"


def configured_url() -> str | None:
    """PREFECT_API_URL from the environment, else from Prefect's profile (None when neither:
    Prefect would start a temporary API in the process)."""
    if os.environ.get("PREFECT_API_URL"):
        return os.environ["PREFECT_API_URL"]
    from prefect.settings import get_current_settings

    return get_current_settings().api.url


def _reason(exc: httpx.HTTPError) -> str:
    import httpx

    if isinstance(exc, httpx.ConnectError):
        return "connection refused" if "refused" in str(exc).lower() else f"cannot connect ({exc})"
    if isinstance(exc, httpx.TimeoutException):
        return "no answer (timed out)"
    return f"{type(exc).__name__}: {exc}"


def problem(url: str, timeout_s: float = 2.0) -> str | None:
    """Why the API at `url` is not usable now (one short phrase), or None when it answers."""
    import httpx  # (only when asked: the CLI starts without it)

    try:
        response = httpx.get(url.rstrip("/") + "/health", timeout=timeout_s)
    except httpx.HTTPError as exc:
        return _reason(exc)
    if response.status_code != 200:
        return f"/health answered HTTP {response.status_code} (is this a Prefect API URL?)"
    return None


def wait_until_up(url: str, wait_s: float, on_wait: Callable[[str], None] | None = None,
                  poll_s: float = 0.5) -> None:  # fmt: skip
    """Return once the API answers; a server still starting is waited for up to `wait_s`
    (said once through `on_wait`). Else PrefectUnavailableError, in one line."""
    deadline = time.monotonic() + wait_s
    found = problem(url)
    said = False
    while found is not None and time.monotonic() < deadline:
        if not said and on_wait is not None:
            on_wait(f"waiting up to {wait_s:g} s for the Prefect API at {url} ({found})")
            said = True
        time.sleep(poll_s)
        found = problem(url)
    if found is not None:
        waited = f" after {wait_s:g} s" if wait_s > 0 else ""
        raise PrefectUnavailableError(
            f"the Prefect API at {url} does not answer{waited}: {found}; {START_HINT}"
        )
