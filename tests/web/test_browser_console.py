"""The console in a real browser (Debian's chromium through Playwright): the list, a filter,
an episode, the scrubber, a verdict with a note by keyboard, and the history, SQL and
`raiden status` agreeing. Screenshots of both pages are kept in the test's directory."""

from __future__ import annotations

import json
import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from sqlalchemy import text
from typer.testing import CliRunner

from raiden_platform.cli.app import app as cli
from raiden_platform.db import runs
from raiden_platform.db.engine import session_scope
from raiden_platform.db.runs import CheckRecord, RunOutcome
from tests.fixtures.rows import add_episode, validation_run
from tests.web.browser import Held, open_page, serve_app
from tests.web.conftest import FRAMES, Console, make_console

pytestmark = pytest.mark.slow


def _bigger_frames(processed: Path) -> None:
    """160x120 frames with a square moving across, so the screenshots show something."""
    for camera in ("scene", "left_wrist"):
        for frame in range(FRAMES):
            colour = np.full((120, 160, 3), (60, 90, 40), np.uint8)
            x = 10 + frame * 6
            cv2.rectangle(colour, (x, 40), (x + 30, 70), (30, 30, 220), -1)
            cv2.imwrite(str(processed / "rgb" / camera / f"{frame:06d}.png"), colour)
            ramp = np.tile(np.linspace(600, 1400, 160), (120, 1)).astype(np.uint16)
            ramp[40:70, x : x + 30] = 500
            ramp[:8] = 0  # no depth at the top
            cv2.imwrite(str(processed / "depth" / camera / f"{frame:06d}.png"), ramp)


Served = tuple[Console, str, Held]
MAIN_PICTURE_LOADED = "img => img.complete && !img.hasAttribute('aria-busy')"


@pytest.fixture
def served(tmp_path: Path, sqlite_template: Path) -> Iterator[Served]:
    for console in make_console(tmp_path, sqlite_template):
        _bigger_frames(console.data_dir / "processed/pick_cube/0000")
        held = Held(console.client.app)
        with serve_app(held) as url:
            yield console, url, held


def test_review_an_episode_in_the_browser(served: Served, browser: Any, tmp_path: Path) -> None:
    from playwright.sync_api import expect

    console, url, held = served
    with open_page(browser, f"{url}/episodes", timeout_ms=10_000) as page:
        expect(page.get_by_role("heading", name="Episodes")).to_be_visible()
        expect(page.get_by_text("4 episodes")).to_be_visible()
        page.screenshot(path=str(tmp_path / "episodes.png"), full_page=True)

        page.get_by_label("task", exact=True).select_option("pick_cube")
        page.get_by_role("button", name="Filter").click()
        expect(page).to_have_url(re.compile(r"/episodes\?task=pick_cube"))
        expect(page.get_by_text("1 episode", exact=True)).to_be_visible()
        page.get_by_role("link", name=str(console.episode_id)[:8]).click()
        expect(page.get_by_role("heading", name="Episode pick_cube/0000")).to_be_visible()

        scene = page.get_by_role("region", name="camera scene")
        scene.get_by_role("slider", name="scene frame").fill("7")
        expect(scene.locator("img.rgb-main")).to_have_attribute(
            "src", re.compile(r"/rgb/scene/7\.png$")
        )
        expect(scene.get_by_text("frame 7 of 20")).to_be_visible()
        wrist = page.get_by_role("region", name="camera left_wrist")
        expect(wrist.locator("img.depth-main")).to_have_attribute(
            "src", re.compile(r"/depth/left_wrist/7\.png\?lo=")
        )
        # The strip's last frame, its picture slow to come (as on a loaded machine): the page
        # says frame 19 at once and shows the picture when it has arrived.
        held.hold(r"/rgb/scene/19\.png$")
        page.get_by_role("button", name="left_wrist frame 19").click()
        expect(scene.get_by_text("frame 19 of 20")).to_be_visible()
        main = scene.locator("img.rgb-main")
        expect(main).to_have_attribute("aria-busy", "true")
        held.release()
        page.wait_for_function(MAIN_PICTURE_LOADED, arg=main.element_handle())
        shown = main.evaluate("img => [img.currentSrc, img.naturalWidth, img.dataset.frame]")
        assert shown[0].endswith("/rgb/scene/19.png") and shown[1:] == [160, "19"]
        page.screenshot(path=str(tmp_path / "episode.png"), full_page=True)

        page.get_by_label("Note").fill("the cube slides <out> of the grip")
        page.get_by_role("heading", name="Episode pick_cube/0000").click()  # leave the text box
        page.keyboard.press("f")  # failure, with the note typed above
        expect(page.get_by_role("status").filter(has_text="Saved")).to_have_text(
            "Saved: verdict, note."
        )
        history = page.get_by_role("region", name="review history")
        expect(
            history.get_by_role("row", name=re.compile("verdict pending failure"))
        ).to_be_visible()
        expect(history.get_by_text("the cube slides <out> of the grip")).to_be_visible()
        expect(page.locator("#verdict")).to_have_text("failure")
        page.screenshot(path=str(tmp_path / "episode-reviewed.png"), full_page=True)

    with session_scope(console.sessions) as session:
        rows = session.execute(
            text(
                "SELECT e.verdict, r.field, r.new_value, r.reviewer FROM "
                "episode_reviews r JOIN episodes e ON e.id = r.episode_id "
                "ORDER BY r.id"
            )
        ).all()
    assert [tuple(r) for r in rows] == [
        ("failure", "verdict", "failure", "tester"),
        ("failure", "note", "the cube slides <out> of the grip", "tester"),
    ]
    status = CliRunner().invoke(cli, ["status", "--json", "--task", "pick_cube"])
    assert json.loads(status.stdout)["episodes"][0]["verdict"] == "failure"


def test_j_and_k_walk_the_list(served: Served, browser: Any) -> None:
    from playwright.sync_api import expect

    console, url, _ = served
    newest_first = list(reversed([console.episode_id, *console.others]))
    with open_page(browser, f"{url}/episodes/{newest_first[0]}") as page:
        page.keyboard.press("j")
        expect(page).to_have_url(re.compile(str(newest_first[1])))
        page.keyboard.press("j")
        expect(page).to_have_url(re.compile(str(newest_first[2])))
        page.keyboard.press("k")
        expect(page).to_have_url(re.compile(str(newest_first[1])))
        page.keyboard.press("u")  # nobody has reviewed anything: the first after this one
        expect(page).to_have_url(re.compile(str(newest_first[2])))


def test_scrubbing_asks_for_the_latest_frame_only(served: Served, browser: Any) -> None:
    """While one frame's picture is on its way, moving on over frames 2..12 asks for none of
    them: when it arrives, the page asks for 12, the frame the scrubber is at."""
    from playwright.sync_api import expect

    console, url, held = served
    scene_pictures = rf"/episodes/{console.episode_id}/rgb/scene/(\d+)\.png$"
    with open_page(browser, f"{url}/episodes/{console.episode_id}", timeout_ms=10_000) as page:
        scene = page.get_by_role("region", name="camera scene")
        main = scene.locator("img.rgb-main")
        page.wait_for_function(MAIN_PICTURE_LOADED, arg=main.element_handle())
        held.hold(r"/rgb/scene/1\.png$")
        slider = scene.get_by_role("slider", name="scene frame")
        started = time.monotonic()
        for frame in range(1, 13):
            slider.fill(str(frame))
        # Past 10 s the page gives up waiting on frame 1 (a stalled load) and asks again.
        assert time.monotonic() - started < 10, "the machine is too slow for this test"
        expect(scene.get_by_text("frame 12 of 20")).to_be_visible()
        expect(main).to_have_attribute("aria-busy", "true")
        assert main.evaluate("img => img.dataset.frame") == "1"
        held.release()
        expect(main).to_have_attribute("data-frame", "12")
        page.wait_for_function(MAIN_PICTURE_LOADED, arg=main.element_handle())
        assert main.evaluate("img => img.currentSrc").endswith("/rgb/scene/12.png")
    asked = [int(re.search(scene_pictures, e)[1]) for e in held.requests(scene_pictures)]  # type: ignore[index]
    assert asked == [0, 1, 12]


def test_the_keys_work_after_the_scrubber_and_the_checkbox(served: Served, browser: Any) -> None:
    """A reviewer drags the scrubber, then presses s; ticks 'exclude', then presses f. Neither
    control is a text box, so the keys still act (a text box keeps them: see above)."""
    from playwright.sync_api import expect

    console, url, _ = served
    with open_page(browser, f"{url}/episodes/{console.episode_id}", timeout_ms=10_000) as page:
        slider = page.get_by_role("slider", name="scene frame")
        slider.fill("5")
        expect(slider).to_be_focused()
        page.keyboard.press("s")
        expect(page.get_by_role("status").filter(has_text="Saved")).to_have_text("Saved: verdict.")
        expect(page.locator("#verdict")).to_have_text("success")
        box = page.get_by_role("checkbox", name="Exclude from datasets")
        box.check()
        expect(box).to_be_focused()
        page.keyboard.press("f")
        saved = page.get_by_role("status").filter(has_text="Saved")
        expect(saved).to_have_text("Saved: verdict, excluded.")
    row = console.episode()
    assert (row.verdict.value, row.excluded) == ("failure", True)


def test_long_messages_wrap_inside_the_window(served: Served, browser: Any) -> None:
    """Check messages, run errors and notes are long sentences: the page wraps them rather
    than growing wider than the window (no sideways scrolling to read a check)."""
    console, url, _ = served
    sentence = "16 missing frames in left_wrist, over the limit of 3 per camera " * 4
    with session_scope(console.sessions) as session:
        run_id = validation_run(
            session, console.episode_id,
            CheckRecord("dropped_frames", False, "error", 16, 3, sentence),
        )  # fmt: skip
        error = f"validation failed: {sentence}"
        runs.finish_run(session, run_id, RunOutcome.FAILED, error=error)
    with open_page(browser, f"{url}/episodes/{console.episode_id}") as page:
        page.get_by_role("cell", name=sentence.strip(), exact=True).wait_for()
        widths = page.evaluate("[document.documentElement.scrollWidth, window.innerWidth]")
    assert widths[0] <= widths[1], f"the page is {widths[0]} px wide in a {widths[1]} px window"


def test_the_pages_load_cleanly_and_page_links_stand_apart(served: Served, browser: Any) -> None:
    """No request of either page fails (the browser asks for a favicon too), no script
    error, and on a list of several pages 'previous page' and 'next page' are two links
    with space between them."""
    from playwright.sync_api import expect

    console, url, _ = served
    with session_scope(console.sessions) as session:
        for index in range(3, 103):  # stack/0000..0002 are the fixture's
            add_episode(session, index, task="stack", teacher="ada")
    problems: list[str] = []
    page = browser.new_page()
    page.on("console", lambda m: m.type == "error" and problems.append(m.text))
    page.on("pageerror", lambda e: problems.append(str(e)))
    page.on("requestfailed", lambda r: problems.append(f"failed {r.url}"))
    try:
        page.goto(f"{url}/episodes?page=2")
        pages = page.get_by_role("navigation", name="pages")
        previous, following = (
            pages.get_by_role("link", name="previous page"),
            pages.get_by_role("link", name="next page"),
        )
        expect(following).to_be_visible()
        left, right = previous.bounding_box(), following.bounding_box()
        assert left is not None and right is not None
        assert right["x"] - (left["x"] + left["width"]) >= 8, (left, right)
        page.goto(f"{url}/episodes/{console.episode_id}")
        page.wait_for_load_state("networkidle")
    finally:
        page.close()
    assert problems == []


def test_keep_frames_from_the_scrubber(served: Served, browser: Any) -> None:
    """Trim an idle start and end without typing: scrub to frame 3, 'start here'; scrub to
    15, ']' (end here, frame 15 kept); s saves the verdict and the range."""
    from playwright.sync_api import expect

    console, url, _ = served
    with open_page(browser, f"{url}/episodes/{console.episode_id}", timeout_ms=10_000) as page:
        slider = page.get_by_role("slider", name="scene frame")
        keep = page.get_by_label("Keep frames")
        slider.fill("3")
        page.get_by_role("button", name="start here").click()
        expect(keep).to_have_value("3:")
        slider.fill("15")
        page.keyboard.press("]")
        expect(keep).to_have_value("3:16")
        page.keyboard.press("s")
        saved = page.get_by_role("status").filter(has_text="Saved")
        expect(saved).to_have_text("Saved: verdict, keep_ranges.")
        expect(page.locator("#curation")).to_have_text("included, keeping frames 3:16")
    assert console.episode().keep_ranges == [[3, 16]]
