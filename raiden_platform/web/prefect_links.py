"""Links into the Prefect UI.

Prefect 3.9 serves two UIs from one server: V1 at the UI base (the server root unless
`PREFECT_UI_SERVE_BASE` says otherwise) and V2, the default one, under `<base>/v2`. Only a
request for the bare base is redirected to the preferred UI; a deep link such as
`<base>/runs/flow-run/<id>` is answered by V1 (`create_ui_app` in
prefect/server/api/server.py). So a flow run's page is `<base>/v2/runs/flow-run/<id>`, the
route V2's router declares (`/runs/flow-run/$id`). Prefect Cloud has one UI and no `/v2`.
"""

from __future__ import annotations

import os
from urllib.parse import quote, urlsplit

V2_SEGMENT = "/v2"
FLOW_RUN_ROUTE = "runs/flow-run"


def ui_base_url() -> str | None:
    """The Prefect UI's base: PREFECT_UI_URL, else PREFECT_API_URL without its /api."""
    ui = os.environ.get("PREFECT_UI_URL", "").strip()
    if ui:
        return ui.rstrip("/")
    api = os.environ.get("PREFECT_API_URL", "").strip().rstrip("/")
    return api.removesuffix("/api") if api.endswith("/api") else None


def v2_base_url(ui_url: str) -> str:
    """Where the V2 UI lives for a UI base (given with or without its `/v2`)."""
    base = ui_url.rstrip("/")
    host = urlsplit(base).hostname or ""
    if base.endswith(V2_SEGMENT) or host == "prefect.cloud" or host.endswith(".prefect.cloud"):
        return base
    return base + V2_SEGMENT


def flow_run_url(ui_url: str, flow_run_id: str) -> str:
    """The page of one flow run in the V2 UI."""
    return f"{v2_base_url(ui_url)}/{FLOW_RUN_ROUTE}/{quote(flow_run_id, safe='')}"
