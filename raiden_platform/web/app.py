"""The review console: a Starlette application over the database and the processed files.

`create_app(config)` wires the routes (pages in `pages`, the review action in `actions`,
pictures in `frames`) behind the `Guard` (limits, token, security headers)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import RedirectResponse, Response
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles

from raiden_platform.web import actions, frames, pages
from raiden_platform.web.config import STATIC_DIR, Renderer, WebConfig
from raiden_platform.web.guard import Guard

__all__ = ["WebConfig", "create_app"]

Handler = Callable[[Request], Any]


def create_app(config: WebConfig) -> Guard:
    renderer = Renderer(config)

    def bind(handler: Callable[[Request, WebConfig, Renderer], Any]) -> Handler:
        def endpoint(request: Request) -> Any:
            return handler(request, config, renderer)

        return endpoint

    async def review(request: Request) -> Response:
        return await actions.review(request, config, renderer)

    routes = [
        Route("/", lambda request: RedirectResponse("/episodes", 307)),
        Route("/episodes", bind(pages.episode_list)),
        Route("/episodes/next-unreviewed", bind(pages.next_unreviewed)),
        Route("/episodes/{episode_id}", bind(pages.episode_page)),
        Route("/episodes/{episode_id}/review", review, methods=["POST"]),
        Route("/episodes/{episode_id}/{kind}/{camera}/{frame}.png", bind(frames.frame_image)),
        Mount("/static", StaticFiles(directory=STATIC_DIR), name="static"),
    ]

    async def not_found(request: Request, exc: Exception) -> Response:
        return renderer.message(request, 404, "Not found", "There is no such page here.",
                                episodes="/episodes")  # fmt: skip

    async def method_not_allowed(request: Request, exc: Exception) -> Response:
        text = "Changes are sent as forms (POST) from the episode page."
        return renderer.message(request, 405, "Not allowed", text)

    app = Starlette(routes=routes,
                    exception_handlers={404: not_found, 405: method_not_allowed})  # fmt: skip
    return Guard(app, config.token)
