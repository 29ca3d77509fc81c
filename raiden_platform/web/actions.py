"""The one state-changing request: a review of an episode (verdict, note, exclusion,
keep-ranges), sent as a form with its CSRF token and the review revision the page showed.

On success: 303 back to the episode page, which names what was saved. On refusal (bad input,
a verdict the state machine refuses, a stale form, a bad token): the episode page again with
the reason at the top and a 4xx status; nothing is changed."""

from __future__ import annotations

from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import RedirectResponse, Response

from raiden_platform.db import reviews
from raiden_platform.db.engine import session_scope
from raiden_platform.db.models import Episode
from raiden_platform.db.states import Verdict
from raiden_platform.errors import StaleReviewError, StateTransitionError, UserError
from raiden_platform.web import pages
from raiden_platform.web.config import Renderer, WebConfig
from raiden_platform.web.guard import read_form


def _change(form: dict[str, str], frame_count: int | None) -> reviews.ReviewChange:
    verdict = form.get("verdict", "")
    try:
        chosen = Verdict(verdict) if verdict else None
    except ValueError:
        raise UserError(f"unknown verdict {verdict[:20]!r}") from None
    excluded = ("excluded" in form) if "excluded_shown" in form else None
    keep = None
    if "keep_ranges" in form:
        keep = reviews.parse_keep_ranges(form["keep_ranges"], frame_count) or ()
    return reviews.ReviewChange(verdict=chosen, note=form.get("note"), excluded=excluded,
                                keep_ranges=keep)  # fmt: skip


def _revision(form: dict[str, str]) -> int:
    try:
        return int(form["revision"])
    except (KeyError, ValueError):
        raise UserError("the form has no review revision: reload the page") from None


def _apply(config: WebConfig, episode_id: object, form: dict[str, str]) -> list[str] | None:
    """The fields saved, or None for an unknown episode. Raises UserError for refusals."""
    with session_scope(config.sessions) as session:
        episode = session.get(Episode, episode_id)
        if episode is None:
            return None
        change = _change(form, episode.processed_frame_count)
        written = reviews.review(session, episode.id, change, reviewer=config.reviewer,
                                 expected_revision=_revision(form))  # fmt: skip
        return [entry.field for entry in written]


async def review(request: Request, config: WebConfig, renderer: Renderer) -> Response:
    ref = request.path_params["episode_id"]
    episode_id = pages.parse_episode_id(ref)
    if episode_id is None:
        return pages.unknown_episode(request, renderer, ref)
    headers = {k.lower(): v for k, v in request.headers.items()}
    own_origin = f"{request.url.scheme}://{request.url.netloc}"
    form: dict[str, str] = {}
    try:
        form = await read_form(request.stream, headers.get("content-type", ""))
        config.csrf.check(dict(request.cookies), form, headers, own_origin)
        saved = await run_in_threadpool(_apply, config, episode_id, form)
    except StaleReviewError as exc:
        return await _refused(request, config, renderer, str(exc), 409, form)
    except StateTransitionError as exc:
        return await _refused(request, config, renderer, f"refused: {exc}", 409, form)
    except UserError as exc:
        return await _refused(request, config, renderer, str(exc), 400, form)
    if saved is None:
        return pages.unknown_episode(request, renderer, ref)
    pages.forget(config)  # the per-task counts changed
    list_string = form.get("list", "")
    extra = {"saved": ",".join(saved)} if saved else {"saved": "nothing"}
    return RedirectResponse(pages.episode_url(episode_id, list_string, **extra), 303)


async def _refused(request: Request, config: WebConfig, renderer: Renderer, reason: str,
                   status: int, form: dict[str, str]) -> Response:  # fmt: skip
    return await run_in_threadpool(
        lambda: pages.episode_page(request, config, renderer, error=reason, status_code=status,
                                   list_text=form.get("list", ""), sent=form)
    )  # fmt: skip
