"""What the console refuses: other binds without a token, requests without the token, state
changes without a POST and its CSRF token, paths out of the data dir, oversized queries."""

from __future__ import annotations

import os
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest
from typer.testing import CliRunner

from raiden_platform.cli.app import app as cli
from raiden_platform.errors import ConfigError
from raiden_platform.web.server import check_bind, is_loopback
from tests.web.browser import free_port
from tests.web.conftest import Console, make_console

TOKEN = "s3cret-token-for-tests"


@pytest.fixture
def guarded(tmp_path: Path, sqlite_template: Path) -> Iterator[Console]:
    yield from make_console(tmp_path, sqlite_template, token=TOKEN)


def test_binding_off_loopback_needs_a_token() -> None:
    for host in ("127.0.0.1", "::1", "localhost", "127.0.0.2"):
        assert is_loopback(host)
        check_bind(host, None)
    for host in ("0.0.0.0", "192.168.1.20", "::", "raiden.lab"):
        with pytest.raises(ConfigError, match="without a token: set RAIDEN_WEB_TOKEN"):
            check_bind(host, None)
    with pytest.raises(ConfigError, match="too short"):
        check_bind("0.0.0.0", "short")
    check_bind("0.0.0.0", TOKEN)


def test_raiden_web_refuses_to_start_on_another_address() -> None:
    result = CliRunner().invoke(cli, ["web", "--host", "0.0.0.0", "--port", "1"])
    assert result.exit_code == 2
    assert result.stderr.strip().startswith("error: raiden web will not listen on 0.0.0.0")
    assert len(result.stderr.strip().splitlines()) == 1


def test_a_port_in_use_is_one_line_and_nothing_is_announced(console: Console) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        result = CliRunner().invoke(cli, ["web", "--port", str(port)])
    assert result.exit_code == 2 and "review console at" not in result.stdout
    assert result.stderr.strip() == (
        f"error: port {port} on 127.0.0.1 is in use (another raiden web?): choose another "
        "with --port"
    )


def test_the_address_shown_carries_the_token(
    console: Console, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`RAIDEN_WEB_TOKEN=$(openssl rand -hex 16) raiden web --host ...`: the printed line is
    where the operator learns the token, so it is the whole address to open."""
    from raiden_platform.web import server

    served: list[int] = []

    def serve(settings: object, sessions: object, sock: socket.socket) -> None:
        with sock:
            served.append(sock.getsockname()[1])

    monkeypatch.setattr(server, "serve", serve)
    monkeypatch.setenv("RAIDEN_WEB_TOKEN", TOKEN)
    port = free_port()
    result = CliRunner().invoke(cli, ["web", "--port", str(port)])
    assert result.exit_code == 0, result.stderr
    assert f"review console at http://127.0.0.1:{port}/?token={TOKEN} as " in result.stdout
    assert served == [port]  # the socket it was handed is bound, before the line was shown


def test_every_request_needs_the_token(guarded: Console) -> None:
    client = guarded.client
    refused = client.get("/episodes")
    assert refused.status_code == 401 and "needs its token" in refused.text
    assert client.get(f"/episodes/{guarded.episode_id}/rgb/scene/1.png").status_code == 401
    assert client.get("/episodes?token=wrong").status_code == 401
    assert client.get("/episodes", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200
    login = client.get(f"/episodes?task=stack&token={TOKEN}", follow_redirects=False)
    assert login.status_code == 303 and login.headers["location"] == "/episodes?task=stack"
    assert "httponly" in login.headers["set-cookie"].lower()
    assert client.get("/episodes?task=stack").status_code == 200  # the cookie now
    assert TOKEN not in client.get("/episodes").text


def test_state_changes_need_a_post_with_the_csrf_token(console: Console) -> None:
    url = f"/episodes/{console.episode_id}/review"
    assert console.client.get(url).status_code == 405
    page = console.client.get(f"/episodes/{console.episode_id}")
    good = {"csrf": console.csrf(page.text), "revision": "0", "verdict": "failure"}
    for form, headers in [
        ({**good, "csrf": ""}, {}),
        ({**good, "csrf": "0" * 64}, {}),
        (good, {"Origin": "http://evil.example"}),
    ]:
        response = console.client.post(url, data=form, headers=headers, follow_redirects=False)
        assert response.status_code == 400, form
        assert "security token" in response.text or "may not change" in response.text
    fresh = console.client.__class__(console.client.app, base_url="http://127.0.0.1:8765")
    assert fresh.post(url, data=good, follow_redirects=False).status_code == 400  # no cookie
    assert console.episode().verdict.value == "pending"
    assert console.client.post(url, data=good, follow_redirects=False).status_code == 303


def test_paths_out_of_the_data_dir_are_refused(console: Console) -> None:
    base = f"/episodes/{console.episode_id}"
    for path in (
        "rgb/..%2F..%2F..%2Fetc/1.png",
        "rgb/%2E%2E/1.png",
        "rgb/scene/..%2F1.png",
        "rgb/scene/-1.png",
        "rgb/scene/1e3.png",
        "raw/scene/1.png",
    ):
        response = console.client.get(f"{base}/{path}")
        assert response.status_code in (400, 404), path
        assert response.headers["content-type"].startswith("text/"), path
    secret = console.data_dir.parent / "secret.png"
    secret.write_bytes(b"\x89PNG not yours")
    frame = console.data_dir / "processed/pick_cube/0000/rgb/scene/000005.png"
    frame.unlink()
    frame.symlink_to(secret)
    response = console.client.get(f"{base}/rgb/scene/5.png")
    assert response.status_code == 400 and "outside the data dir" in response.text
    assert b"not yours" not in response.content
    # A processed directory that is itself a link out of the data dir is not read at all.
    processed = console.data_dir / "processed/pick_cube/0000"
    outside = console.data_dir.parent / "elsewhere"
    processed.rename(outside)
    os.symlink(outside, processed)
    page = console.client.get(base)
    assert "the processed files are gone" in page.text
    assert console.client.get(f"{base}/rgb/scene/1.png").status_code == 404


def test_oversized_queries_are_refused(console: Console) -> None:
    long_value = console.client.get("/episodes", params={"task": "x" * 600})
    assert long_value.status_code == 400 and "longer than 512 characters" in long_value.text
    long_query = console.client.get("/episodes?" + "&".join(f"p{i}={'y' * 100}" for i in range(30)))
    assert long_query.status_code == 414
    many = console.client.get("/episodes?" + "&".join(f"p{i}=1" for i in range(40)))
    assert many.status_code == 400 and "more than 32" in many.text
    assert console.client.get("/episodes/" + "a" * 600).status_code == 414
    big_note = console.review(note="n" * 70_000)
    assert big_note.status_code == 400 and "larger than 64 KiB" in big_note.text
    assert console.episode().review_revision == 0


def test_responses_carry_the_security_headers(console: Console) -> None:
    for url in ("/episodes", f"/episodes/{console.episode_id}", "/static/console.js", "/nope"):
        response = console.client.get(url)
        assert "script-src 'self'" in response.headers["content-security-policy"], url
        assert response.headers["x-frame-options"] == "DENY"
        assert response.headers["x-content-type-options"] == "nosniff"
    page = console.client.get("/episodes").text
    assert "<script>" not in page.replace('<script src="/static/', "")  # no inline script


def test_without_a_token_only_loopback_names_are_answered(console: Console) -> None:
    """A page on another site that rebinds its name to 127.0.0.1 cannot read the console."""
    for host in ("127.0.0.1:8765", "localhost:8765", "[::1]:8765"):
        assert console.client.get("/episodes", headers={"Host": host}).status_code == 200, host
    rebound = console.client.get("/episodes", headers={"Host": "evil.example:8765"})
    assert rebound.status_code == 421 and "pick_cube" not in rebound.text


def test_with_a_token_any_host_name_may_ask(guarded: Console) -> None:
    headers = {"Host": "raiden-lab.local:8765", "Authorization": f"Bearer {TOKEN}"}
    assert guarded.client.get("/episodes", headers=headers).status_code == 200
