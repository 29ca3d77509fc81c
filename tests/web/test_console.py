"""The console's pages and its review action, through the ASGI app (no browser)."""

from __future__ import annotations

import re
import shutil

import cv2
import numpy as np
from sqlalchemy import select, text

from raiden_platform.db import reviews, runs
from raiden_platform.db.engine import session_scope
from raiden_platform.db.models import Episode, Task
from raiden_platform.db.runs import CheckRecord, RunOutcome
from raiden_platform.db.states import RecordingState, Verdict
from tests.fixtures.rows import validation_run
from tests.web.conftest import FRAMES, Console


def test_the_list_filters_sorts_and_counts_by_task(console: Console) -> None:
    page = console.client.get("/episodes")
    assert page.status_code == 200
    assert "4 episodes" in page.text and "pick_cube/0000" in page.text
    assert "stack/0002" in page.text
    stack = console.client.get("/episodes?task=stack&teacher=bob&verdict=success")
    assert "3 episodes" in stack.text and "pick_cube/0000" not in stack.text
    assert console.client.get("/episodes?verdict=pending").text.count("pick_cube/0000") == 1
    assert "1 episode<" in console.client.get("/episodes?state=uploaded").text
    assert "no episodes match" in console.client.get("/episodes?since=2030-01-01").text
    assert "4 episodes" in console.client.get("/episodes?since=2026-12-01&until=2026-12-01").text
    # Sorted by task ascending: pick_cube before stack; descending the other way.
    ascending = console.client.get("/episodes?sort=task&order=asc").text
    assert ascending.index("pick_cube/0000") < ascending.index("stack/0000")
    descending = console.client.get("/episodes?sort=task").text
    assert descending.index("stack/0000") < descending.index("pick_cube/0000")
    # The per-task counts, as `raiden status` shows them.
    summary = page.text[page.text.index("<h2>Tasks</h2>") :]
    assert re.search(r">stack</a></td>\s*<td class=\"num\">3</td><td class=\"num\">3</td>", summary)


def test_filters_on_failed_checks_of_the_latest_run(console: Console) -> None:
    first, second = console.others[0], console.others[1]
    with session_scope(console.sessions) as session:
        validation_run(session, first, CheckRecord("dropped_frames", False, "error", 3, 0, ""))
        validation_run(session, second, CheckRecord("sync_error_p99_ms", False, "error", 9, 5, ""))
        validation_run(session, first, CheckRecord("dropped_frames", True, "error", 0, 0, ""))
    # others[0] passed on its re-run: only others[1] has a failed check now.
    assert "1 episode<" in console.client.get("/episodes?check=*").text
    assert "1 episode<" in console.client.get("/episodes?check=sync_error_p99_ms").text
    assert "no episodes match" in console.client.get("/episodes?check=dropped_frames").text


def test_bad_filters_say_which_and_list_nothing(console: Console) -> None:
    for query, fragment in [
        ("verdict=great", "unknown verdict"),
        ("state=done", "unknown state"),
        ("since=yesterday", "is not a date (YYYY-MM-DD)"),
        ("sort=colour", "unknown sort"),
        ("page=0", "page must be"),
        ("task=nope", "unknown task &#39;nope&#39;"),
        ("reviewed=maybe", "reviewed must be yes or no"),
    ]:
        response = console.client.get(f"/episodes?{query}")
        assert response.status_code == 400, query
        assert fragment in response.text, query
        assert "pick_cube/0000" not in response.text


def test_the_list_pages(console: Console) -> None:
    from tests.fixtures.rows import add_episode

    with session_scope(console.sessions) as session:
        for index in range(3, 60):
            add_episode(session, index, task="stack", teacher="bob")
    first = console.client.get("/episodes?task=stack").text
    assert "60 episodes, page 1 of 2" in first and 'rel="next"' in first
    second = console.client.get("/episodes?task=stack&page=2").text
    assert "page 2 of 2" in second and "stack/0000" in second and "stack/0059" not in second


def test_the_episode_page_shows_frames_depth_plots_checks_runs_and_places(console: Console) -> None:
    with session_scope(console.sessions) as session:
        run_id = validation_run(
            session,
            console.episode_id,
            CheckRecord("sync_error_p99_ms", True, "error", 1.25, 5.0, "p99 1.25 ms"),
            CheckRecord("depth_valid_ratio", False, "warning", 0.42, 0.5, "few depth pixels"),
            flow_run_id="5e1f7b2a-0000-4000-8000-00000000abcd",
        )
        runs.finish_run(session, run_id, RunOutcome.COMPLETED)
    page = console.client.get(f"/episodes/{console.episode_id}")
    assert page.status_code == 200
    html = page.text
    for camera in ("scene", "left_wrist"):
        assert f'aria-label="{camera} frame"' in html
        assert html.count(f"/rgb/{camera}/") >= 8  # main view and the strip
        assert f'max="{FRAMES - 1}"' in html
    assert html.count('class="legend"') == 2 and " m</text>" in html  # metric legend
    assert html.count('<svg class="plot"') == 14 + 2  # joints, and sync error per camera
    assert "left gripper" in html and "right joint 6" in html
    assert "sync error: mean 1.00 ms" in html  # left_wrist lands 1 ms after the grid
    assert "sync_error_p99_ms" in html and ">1.25<" in html and ">5<" in html
    assert "depth_valid_ratio" in html and "FAILED" in html and "0.42" in html
    assert (
        'href="http://127.0.0.1:4200/v2/runs/flow-run/5e1f7b2a-0000-4000-8000-00000000abcd"' in html
    )
    assert "processed/pick_cube/0000</code> (read from the data dir)" in html
    assert "raw/pick_cube/0000" in html


def test_frames_and_depth_pictures(console: Console) -> None:
    base = f"/episodes/{console.episode_id}"
    rgb = console.client.get(f"{base}/rgb/scene/3.png")
    assert rgb.status_code == 200 and rgb.headers["content-type"] == "image/png"
    assert (
        rgb.content
        == (console.data_dir / "processed/pick_cube/0000/rgb/scene/000003.png").read_bytes()
    )
    depth = console.client.get(f"{base}/depth/scene/3.png?lo=700&hi=900")
    image = cv2.imdecode(np.frombuffer(depth.content, np.uint8), cv2.IMREAD_UNCHANGED)
    assert image.shape == (6, 8, 3)  # a colour picture of the depth
    raw = cv2.imread(
        str(console.data_dir / "processed/pick_cube/0000/depth/scene/000003.png"),
        cv2.IMREAD_UNCHANGED,
    )
    assert (image[raw == 0] == 0).all() and (image[raw > 0].sum(axis=1) > 0).all()
    assert console.client.get(f"{base}/depth/scene/3.png?lo=900&hi=700").status_code == 400
    assert console.client.get(f"{base}/rgb/scene/99.png").status_code == 404
    assert console.client.get(f"{base}/rgb/nocam/1.png").status_code == 404


def test_a_verdict_with_a_note_is_saved_with_its_history(console: Console) -> None:
    response = console.review(
        verdict="failure", note="gripper slips at 0.4 s", keep_ranges="2:18", excluded="on"
    )
    assert response.status_code == 303
    page = console.client.get(response.headers["location"])
    assert "Saved: verdict, excluded, keep_ranges, note." in page.text
    assert "gripper slips at 0.4 s" in page.text and ">tester<" in page.text
    episode = console.episode()
    assert (episode.verdict, episode.excluded, episode.keep_ranges) == (
        Verdict.FAILURE,
        True,
        [[2, 18]],
    )
    with session_scope(console.sessions) as session:
        rows = session.execute(
            text("SELECT field, old_value, new_value, reviewer FROM episode_reviews ORDER BY id")
        ).all()
    assert [tuple(r) for r in rows] == [
        ("verdict", "pending", "failure", "tester"),
        ("excluded", "false", "true", "tester"),
        ("keep_ranges", "all", "2:18", "tester"),
        ("note", None, "gripper slips at 0.4 s", "tester"),
    ]


def test_a_stale_form_says_so_and_changes_nothing(console: Console) -> None:
    page = console.client.get(f"/episodes/{console.episode_id}")
    stale = {"csrf": console.csrf(page.text), "revision": "0", "verdict": "failure"}
    assert console.review(note="someone else first").status_code == 303
    response = console.client.post(
        f"/episodes/{console.episode_id}/review", data=stale, follow_redirects=False
    )
    assert response.status_code == 409
    assert (
        "was reviewed again by tester" in response.text and "nothing was changed" in response.text
    )
    assert console.episode().verdict is Verdict.PENDING


def test_a_verdict_the_state_machine_refuses(console: Console) -> None:
    with session_scope(console.sessions) as session:
        session.get(Episode, console.others[0]).recording_state = RecordingState.DISCARDED  # type: ignore[union-attr]
    response = console.review(console.others[0], verdict="failure", note="x")
    assert response.status_code == 409 and "refused" in response.text
    assert "recording state cannot go from &#39;discarded&#39;" in response.text
    assert console.episode(console.others[0]).verdict is Verdict.SUCCESS
    with session_scope(console.sessions) as session:
        assert reviews.history(session, console.others[0]) == []


def test_bad_review_input_is_refused(console: Console) -> None:
    for form, fragment in [
        ({"keep_ranges": "0:99"}, "ends after the last frame"),
        ({"keep_ranges": "ten:20"}, "not START:STOP"),
        ({"verdict": "great"}, "unknown verdict"),
        ({"revision": "x"}, "no review revision"),
    ]:
        response = console.review(**form)
        assert response.status_code == 400, form
        assert fragment in response.text, form
    assert console.episode().review_revision == 0


def test_saving_an_unchanged_form_says_so(console: Console) -> None:
    response = console.review(verdict="", keep_ranges="")
    assert response.status_code == 303 and response.headers["location"].endswith("saved=nothing")
    page = console.client.get(response.headers["location"]).text
    assert "Nothing to save: the form said what the episode already has." in page
    assert console.episode().review_revision == 0


def test_a_refused_review_keeps_what_was_typed(console: Console) -> None:
    """A typo in the keep-ranges, or a stale form, does not lose the note being written."""
    note = "the cube slides <out> of the grip"
    refused = console.review(verdict="failure", note=note, keep_ranges="0:99", excluded="on")
    assert refused.status_code == 400
    html = refused.text
    assert f">{note.replace('<', '&lt;').replace('>', '&gt;')}</textarea>" in html
    assert 'name="keep_ranges" value="0:99"' in html
    assert re.search(r'name="excluded" checked', html)
    assert console.episode().review_revision == 0  # nothing saved
    fresh = console.client.get(f"/episodes/{console.episode_id}").text
    assert "></textarea>" in fresh and 'name="excluded" checked' not in fresh


def test_unknown_episodes_and_gone_files(console: Console) -> None:
    for ref in ("00000000-0000-4000-8000-00000000dead", "not-a-uuid"):
        response = console.client.get(f"/episodes/{ref}")
        assert response.status_code == 404 and "Unknown episode" in response.text
    unprocessed = console.client.get(f"/episodes/{console.others[0]}")
    assert unprocessed.status_code == 200 and "not processed yet (processing state none)" in (
        unprocessed.text
    )
    with session_scope(console.sessions) as session:
        session.get(Episode, console.others[0]).recording_state = RecordingState.DISCARDED  # type: ignore[union-attr]
    discarded = console.client.get(f"/episodes/{console.others[0]}").text
    assert "discarded: never processed" in discarded and "not processed yet" not in discarded
    shutil.rmtree(console.data_dir / "processed")
    page = console.client.get(f"/episodes/{console.episode_id}")
    assert page.status_code == 200
    assert (
        "the processed files are gone: processed/pick_cube/0000 is not in the data dir" in page.text
    )
    assert 'aria-label="review"' in page.text  # reviewing still works without pictures
    assert console.review(verdict="success").status_code == 303


def test_pictures_come_from_the_object_store_when_the_data_dir_lost_them(console: Console) -> None:
    from raiden_platform.db import files
    from raiden_platform.db.states import FileKind
    from raiden_platform.storage import LocalObjectStore, sha256_file, upload_tree

    processed = console.data_dir / "processed/pick_cube/0000"
    entries = [
        (p.relative_to(processed).as_posix(), sha256_file(p), p.stat().st_size)
        for p in sorted(processed.rglob("*"))
        if p.is_file()
    ]
    store = LocalObjectStore(console.data_dir / "object-store")
    results = upload_tree(
        store, processed, f"raiden/sim/pick_cube/{console.episode_id}/processed", entries
    )
    with session_scope(console.sessions) as session:
        files.record_files(
            session,
            console.episode_id,
            FileKind.PROCESSED,
            [files.FileRecord(path, size, sha) for path, sha, size in entries],
        )
        prefix = f"raiden/sim/pick_cube/{console.episode_id}/processed/"
        files.record_uploads(
            session,
            console.episode_id,
            FileKind.PROCESSED,
            {r.key.removeprefix(prefix): r.key for r in results},
        )
    expected = (processed / "rgb/scene/000004.png").read_bytes()
    shutil.rmtree(processed)
    page = console.client.get(f"/episodes/{console.episode_id}")
    assert (
        "(read from the object store)" in page.text and page.text.count('<svg class="plot"') == 16
    )
    assert console.client.get(f"/episodes/{console.episode_id}/rgb/scene/4.png").content == expected


def test_task_names_instructions_and_notes_are_escaped(console: Console) -> None:
    script = "<script>alert('x')</script>"
    with session_scope(console.sessions) as session:
        session.scalar(select(Task).where(Task.name == "pick_cube")).instruction = script  # type: ignore[union-attr]
    console.review(note='<img src=x onerror="alert(1)">')
    html = console.client.get(f"/episodes/{console.episode_id}").text
    assert script not in html and "&lt;script&gt;alert(&#39;x&#39;)&lt;/script&gt;" in html
    assert "<img src=x" not in html and "&lt;img src=x onerror=&#34;alert(1)&#34;&gt;" in html


def test_next_unreviewed_and_neighbours_follow_the_list(console: Console) -> None:
    stack = "task=stack"
    ordered = list(reversed(console.others))  # newest first
    page = console.client.get(f"/episodes/{ordered[1]}", params={"list": stack}).text
    assert f"/episodes/{ordered[0]}?list=task%3Dstack" in page  # previous
    assert f"/episodes/{ordered[2]}?list=task%3Dstack" in page  # next
    jump = console.client.get(
        "/episodes/next-unreviewed", params={"list": stack}, follow_redirects=False
    )
    assert jump.headers["location"] == f"/episodes/{ordered[0]}?list=task%3Dstack"
    console.review(ordered[0], note="seen")
    jump = console.client.get(
        "/episodes/next-unreviewed",
        params={"list": stack, "after": str(ordered[0])},
        follow_redirects=False,
    )
    assert jump.headers["location"].startswith(f"/episodes/{ordered[1]}")
    for episode_id in ordered[1:]:
        console.review(episode_id, note="seen")
    done = console.client.get("/episodes/next-unreviewed", params={"list": stack})
    assert "Every episode in this list has been reviewed." in done.text
