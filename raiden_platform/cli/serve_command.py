"""`raiden serve`: the processing deployments, served from this process or registered with a
work pool. Needs a Prefect server (`prefect server start`, or PREFECT_API_URL of a lab's)."""

from __future__ import annotations

from typing import Annotated

import typer

from raiden_platform.cli.output import info
from raiden_platform.cli.processing_view import (
    prefect_api_url,
    prepare_prefect_environment,
    require_reachable_api,
)
from raiden_platform.cli.state import CliState
from raiden_platform.errors import UserError


def serve_command(
    ctx: typer.Context,
    pool: Annotated[
        str | None,
        typer.Option(
            "--pool",
            help="Register the deployments with this process work pool and exit. Its "
            "workers (`prefect worker start --pool POOL`) run the flows from their installed "
            "raiden-platform: no checkout needed.",
        ),
    ] = None,
    wait: Annotated[
        float,
        typer.Option(
            "--wait",
            min=0,
            help="Seconds to wait for a Prefect server that is still starting.",
        ),
    ] = 60.0,
) -> None:
    """Process episodes as they are recorded: `process-episode` on each raiden.episode.recorded
    event, `sweep` every sweep_interval_s for anything missed, `reprocess` on demand.

    Watch it at the Prefect UI of $PREFECT_API_URL. Stop with Ctrl-C."""
    cli: CliState = ctx.obj
    prepare_prefect_environment(cli.config_file, quiet_console=False)
    url = prefect_api_url()
    if url is None:
        raise UserError(
            "no Prefect API: start one with `prefect server start` and set "
            "PREFECT_API_URL=http://127.0.0.1:4200/api (see docs/processing.md)"
        )
    cli.sessions()  # the database must be reachable and current before anything is served
    require_reachable_api(wait)  # one line, not Prefect's traceback, if nothing answers there
    settings = cli.settings
    from flows.deployments import deploy_to_pool, serve_here

    if pool is not None:
        for name in deploy_to_pool(settings, pool):
            info(f"deployed {name} to work pool {pool!r}")
        info(
            f"start workers with: prefect worker start --pool {pool} --limit "
            f"{settings.episode_concurrency + 1}"
        )
        return
    info(
        f"serving process-episode (on {settings.rig!r} recordings), sweep every "
        f"{settings.sweep_interval_s:g} s and reprocess, against {url}"
    )
    serve_here(settings)


def register(app: typer.Typer) -> None:
    app.command("serve")(serve_command)
