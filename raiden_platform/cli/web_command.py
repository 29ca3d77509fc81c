"""`raiden web`: the review console in a browser."""

from __future__ import annotations

from typing import Annotated
from urllib.parse import urlencode

import typer

from raiden_platform.cli.output import info
from raiden_platform.cli.state import CliState
from raiden_platform.web import DEFAULT_HOST, DEFAULT_PORT


def web_command(
    ctx: typer.Context,
    host: Annotated[
        str,
        typer.Option("--host", help="Address to listen on; off loopback needs RAIDEN_WEB_TOKEN."),
    ] = DEFAULT_HOST,
    port: Annotated[
        int, typer.Option("--port", "-p", min=1, max=65535, help="TCP port.")
    ] = DEFAULT_PORT,
) -> None:
    """Serve the review console: browse and filter episodes, look at frames, depth, joints and
    checks, set verdicts, notes, exclusion and keep-ranges (with a history). Ctrl-C stops it."""
    # Starlette, Jinja2 and uvicorn load only for this command, not for every `raiden` call.
    from raiden_platform.web.server import check_bind, listen, serve

    cli: CliState = ctx.obj
    settings = cli.settings
    token = settings.web_token.get_secret_value() if settings.web_token else None
    check_bind(host, token)
    sessions = cli.sessions()
    sock = listen(host, port)
    shown = f"[{host}]" if ":" in host else host
    # The whole address, token included (as Jupyter prints its own): with a token made by
    # `$(openssl rand -hex 16)` this line is where the operator learns it.
    address = f"http://{shown}:{port}/" + (f"?{urlencode({'token': token})}" if token else "")
    info(f"review console at {address} as {settings.reviewer} (Ctrl-C stops it)")
    serve(settings, sessions, sock)


def register(app: typer.Typer) -> None:
    app.command("web")(web_command)
