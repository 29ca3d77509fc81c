"""Flow-run links open Prefect's V2 UI, the one the installed Prefect serves by default."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from raiden_platform.web.prefect_links import flow_run_url, ui_base_url, v2_base_url

RUN = "5e1f7b2a-0000-4000-8000-00000000abcd"


@pytest.mark.parametrize(
    ("ui", "expected"),
    [
        ("http://127.0.0.1:4200", f"http://127.0.0.1:4200/v2/runs/flow-run/{RUN}"),
        ("http://127.0.0.1:4200/", f"http://127.0.0.1:4200/v2/runs/flow-run/{RUN}"),
        ("http://127.0.0.1:4200/v2", f"http://127.0.0.1:4200/v2/runs/flow-run/{RUN}"),
        ("http://lab:4200/prefect", f"http://lab:4200/prefect/v2/runs/flow-run/{RUN}"),
        (
            "https://app.prefect.cloud/account/a/workspace/w",
            f"https://app.prefect.cloud/account/a/workspace/w/runs/flow-run/{RUN}",
        ),
    ],
)
def test_flow_run_links_go_to_the_v2_ui(ui: str, expected: str) -> None:
    assert flow_run_url(ui, RUN) == expected


def test_an_id_cannot_leave_the_route() -> None:
    assert flow_run_url("http://h:4200", "../../api/x?y") == (
        "http://h:4200/v2/runs/flow-run/..%2F..%2Fapi%2Fx%3Fy"
    )


def test_the_ui_base_comes_from_prefects_settings(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("PREFECT_UI_URL", raising=False)
    monkeypatch.setenv("PREFECT_API_URL", "http://lab:4200/api/")
    assert ui_base_url() == "http://lab:4200"
    monkeypatch.setenv("PREFECT_UI_URL", "http://ui.lab/prefect/")
    assert ui_base_url() == "http://ui.lab/prefect"
    monkeypatch.delenv("PREFECT_UI_URL")
    monkeypatch.setenv("PREFECT_API_URL", "http://lab:4200/elsewhere")
    assert ui_base_url() is None


def test_the_installed_prefect_serves_v1_at_the_base_and_v2_under_v2() -> None:
    """What the links rely on, read from the installed Prefect's files (importing its server
    takes seconds): V2 is mounted under `<base>/v2`, a deep link under the base is left to V1
    (only the bare base is redirected), and V2's router has the flow-run route. A Prefect
    upgrade that changes any of it fails here, and the links must follow."""
    spec = importlib.util.find_spec("prefect")
    assert spec is not None and spec.origin is not None
    root = Path(spec.origin).parent
    server = (root / "server" / "api" / "server.py").read_text()
    assert 'UI_VERSION_PATH_SEGMENT = "v2"' in server
    assert 'elif relative_path != "/":\n            return await call_next(request)' in server
    bundle = root / "server" / "ui-v2" / "assets"
    assert any("`/runs/flow-run/$id`" in p.read_text(errors="replace")
               for p in bundle.glob("*.js"))  # fmt: skip
    assert v2_base_url("http://127.0.0.1:4200").endswith("/v2")
