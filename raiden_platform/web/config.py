"""What the console's handlers share: its configuration, and the templates that render pages
(Jinja2 with autoescaping on everything: task names, instructions, notes and camera names come
from recordings and people)."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

from jinja2 import Environment, PackageLoader, StrictUndefined
from sqlalchemy.orm import Session, sessionmaker
from starlette.requests import Request
from starlette.responses import HTMLResponse, Response

from raiden_platform.web.guard import CSRF_COOKIE, Csrf
from raiden_platform.web.prefect_links import flow_run_url
from raiden_platform.web.processed import ProcessedFiles

STATIC_DIR = Path(__file__).with_name("static")


@dataclass
class WebConfig:
    """What the console works with, built at the edge (`raiden web`, the tests)."""

    sessions: sessionmaker[Session]
    files: ProcessedFiles
    reviewer: str
    token: str | None = None
    # The Prefect UI's base (http://127.0.0.1:4200): flow-run links go to its V2 UI.
    prefect_ui_url: str | None = None
    csrf: Csrf = field(default_factory=Csrf)
    # name -> (monotonic time, value): slow aggregates the list shows (see pages.cached).
    cache: dict[str, tuple[float, Any]] = field(default_factory=dict)
    depth_ranges: dict[tuple[str, ...], Any] = field(default_factory=dict)


def _when(value: datetime | None) -> str:
    return "-" if value is None else value.strftime("%Y-%m-%d %H:%M:%S")


def _number(value: float | None, digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}g}"


def _static_version() -> str:
    # Cache-busting for our own CSS and JS: the hash of their bytes.
    digest = hashlib.sha256()
    for path in sorted(STATIC_DIR.iterdir()):
        digest.update(path.read_bytes())
    return digest.hexdigest()[:12]


def make_templates() -> Environment:
    env = Environment(
        loader=PackageLoader("raiden_platform.web", "templates"),
        autoescape=True,  # every template, whatever its name
        undefined=StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
    )
    env.filters["when"] = _when
    env.filters["number"] = _number
    env.globals["static_version"] = _static_version()
    env.globals["flow_run_url"] = flow_run_url
    return env


class Renderer:
    """Renders a template into a response, with the page's CSRF token (and its cookie when
    the browser has none yet)."""

    def __init__(self, config: WebConfig) -> None:
        self.config = config
        self.env = make_templates()

    def page(self, request: Request, template: str, status: int = 200, **context: Any) -> Response:
        cookie, new = self.config.csrf.cookie_value(dict(request.cookies))
        html = self.env.get_template(template).render(
            csrf_token=self.config.csrf.form_token(cookie), reviewer=self.config.reviewer,
            **context,
        )  # fmt: skip
        response = HTMLResponse(html, status_code=status, headers={"cache-control": "no-store"})
        if new:
            response.set_cookie(CSRF_COOKIE, cookie, httponly=True, samesite="strict")
        return response

    def message(
        self, request: Request, status: int, title: str, text: str, **links: str
    ) -> Response:
        return self.page(request, "message.html", status, title=title, text=text, links=links)
