"""The console's pages: the episode list, one episode, and the jump to the next unreviewed."""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable
from typing import TypeVar
from urllib.parse import urlencode

from starlette.requests import Request
from starlette.responses import RedirectResponse, Response

from raiden_platform.db import browse, status
from raiden_platform.db.engine import session_scope
from raiden_platform.db.models import Episode
from raiden_platform.db.states import ProcessingState, RecordingState, Verdict
from raiden_platform.errors import UserError
from raiden_platform.web import episode_view, list_params
from raiden_platform.web.config import Renderer, WebConfig
from raiden_platform.web.list_params import PAGE_SIZE, ListView

CHECK_NAMES_TTL_S = 60.0
SUMMARY_TTL_S = 10.0
T = TypeVar("T")
SAVED_FIELDS = ("verdict", "note", "excluded", "keep_ranges")
LIST_COLUMNS = [
    ("task", "task/index"), ("teacher", "teacher"), ("rig", "rig"), ("verdict", "verdict"),
    ("state", "state"), ("frames", "frames"), ("duration", "duration"), ("", "fails"),
    ("", "review"), ("recorded", "recorded (UTC)"),
]  # fmt: skip


def cached(config: WebConfig, name: str, ttl_s: float, compute: Callable[[], T]) -> T:
    """`compute()`, reused for `ttl_s`: the per-task counts (a GROUP BY over every episode)
    and the check names (a DISTINCT over every check) cost more than the rest of the list
    page together. A review made here clears them (`forget`), so its own counts are current;
    other writers' changes show within `ttl_s`."""
    now = time.monotonic()
    hit = config.cache.get(name)
    if hit is not None and now - hit[0] < ttl_s:
        value: T = hit[1]
        return value
    fresh = compute()
    config.cache[name] = (now, fresh)
    return fresh


def forget(config: WebConfig) -> None:
    config.cache.clear()


def state_label(row: browse.EpisodeRow | Episode) -> str:
    """One column for both machines, as `raiden status` shows it."""
    recording = row.recording_state
    if recording is not RecordingState.RECORDED:
        return recording.value
    processing = row.processing_state
    return "recorded" if processing is ProcessingState.NONE else processing.value


def episode_list(request: Request, config: WebConfig, renderer: Renderer) -> Response:
    try:
        view = list_params.parse(dict(request.query_params))
    except UserError as exc:
        return renderer.message(request, 400, "Bad filter", str(exc), episodes="/episodes")
    q = view.query
    with session_scope(config.sessions) as session:
        choices = browse.catalogue_names(session)
        unknown = [
            f"{name} {value!r}"
            for name in ("task", "teacher", "rig")
            if (value := getattr(q, name)) is not None and value not in choices[name]
        ]
        if unknown:
            return renderer.message(request, 400, "Bad filter", f"unknown {unknown[0]}",
                                    episodes="/episodes")  # fmt: skip
        total = browse.count_episodes(session, q)
        rows = browse.list_episodes(session, q, offset=view.offset, limit=PAGE_SIZE)
        summaries = cached(
            config, "summaries", SUMMARY_TTL_S, lambda: status.task_summaries(session)
        )
        checks = cached(
            config, "check_names", CHECK_NAMES_TTL_S, lambda: browse.check_names(session)
        )
    pages = max(1, -(-total // PAGE_SIZE))
    return renderer.page(
        request, "episodes.html", view=view, q=q, rows=rows, total=total, pages=pages,
        summaries=summaries, choices=choices, checks=checks, columns=LIST_COLUMNS,
        verdicts=[v.value for v in Verdict],
        states=[s.value for s in (*ProcessingState, *RecordingState)],
        list_string=list_params.to_string(view), to_string=list_params.to_string,
        sort_link=list_params.sort_link, state_label=state_label,
        message=("Every episode in this list has been reviewed."
                 if request.query_params.get("done") == "reviewed" else None),
    )  # fmt: skip


def _carried_list(request: Request, text: str | None = None) -> tuple[ListView, str]:
    """The list an episode page was opened from (its `list` parameter), or the default."""
    text = request.query_params.get("list", "") if text is None else text
    try:
        view = list_params.parse_string(text)
    except UserError:
        view = ListView(browse.EpisodeQuery())
    return view, list_params.to_string(view)


def parse_episode_id(value: str) -> uuid.UUID | None:
    try:
        return uuid.UUID(value) if len(value) <= 36 else None
    except ValueError:
        return None


def episode_url(episode_id: uuid.UUID, list_string: str, **extra: str) -> str:
    params = {"list": list_string, **extra} if list_string else extra
    return f"/episodes/{episode_id}" + (f"?{urlencode(params)}" if params else "")


def unknown_episode(request: Request, renderer: Renderer, ref: str) -> Response:
    return renderer.message(request, 404, "Unknown episode",
                            f"There is no episode {ref[:40]!r}: pick one from the list.",
                            episodes="/episodes")  # fmt: skip


def episode_page(
    request: Request, config: WebConfig, renderer: Renderer, *, error: str | None = None,
    status_code: int = 200, list_text: str | None = None, sent: dict[str, str] | None = None,
) -> Response:  # fmt: skip
    """The episode page; after a refused review (`error`) its form holds what was `sent`
    (the note, keep-ranges and exclusion typed), so nothing typed is lost."""
    ref = request.path_params["episode_id"]
    episode_id = parse_episode_id(ref)
    if episode_id is None:
        return unknown_episode(request, renderer, ref)
    view, list_string = _carried_list(request, list_text)
    with session_scope(config.sessions) as session:
        episode = session.get(Episode, episode_id)
        if episode is None:
            return unknown_episode(request, renderer, ref)
        page = episode_view.load(session, config.files, episode, config.depth_ranges)
        previous, following = browse.neighbours(session, view.query, episode_id)
        session.expunge_all()
    saved = [f for f in request.query_params.get("saved", "").split(",") if f in SAVED_FIELDS]
    return renderer.page(
        request, "episode.html", status_code, page=page, episode=episode,
        state=state_label(episode), list_string=list_string,
        previous=episode_url(previous, list_string) if previous else None,
        following=episode_url(following, list_string) if following else None,
        next_unreviewed="/episodes/next-unreviewed?" + urlencode(
            {"list": list_string, "after": str(episode_id)}),
        back="/episodes" + (f"?{list_string}" if list_string else ""),
        error=error, saved=saved, verdicts=[v.value for v in Verdict],
        unchanged=request.query_params.get("saved") == "nothing",
        prefect_ui=config.prefect_ui_url, data_dir=config.files.data_dir,
        form=_form_values(episode, page, sent),
    )  # fmt: skip


def _form_values(
    episode: Episode, page: episode_view.EpisodeView, sent: dict[str, str] | None
) -> dict[str, object]:
    """The review form's fields: as stored, or as sent when a review was refused."""
    if sent is None:
        return {"note": "", "keep_ranges": page.keep_ranges_text, "excluded": episode.excluded}
    return {
        "note": sent.get("note", "")[:4000],
        "keep_ranges": sent.get("keep_ranges", page.keep_ranges_text)[:512],
        "excluded": "excluded" in sent if "excluded_shown" in sent else episode.excluded,
    }


def next_unreviewed(request: Request, config: WebConfig, renderer: Renderer) -> Response:
    view, list_string = _carried_list(request)
    after = parse_episode_id(request.query_params.get("after", ""))
    with session_scope(config.sessions) as session:
        found = browse.next_unreviewed(session, view.query, after)
    if found is None:
        return RedirectResponse("/episodes?" + list_params.to_string(view, done="reviewed"), 303)
    return RedirectResponse(episode_url(found, list_string), 303)
