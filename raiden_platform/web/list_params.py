"""The episode list as URL parameters, both ways: every filter, the sort and the page are in
the URL, so any list view can be bookmarked, shared, and carried into an episode page (for
j/k and "next unreviewed")."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from datetime import date
from urllib.parse import parse_qsl, urlencode

from raiden_platform.db.browse import SORTS, EpisodeQuery
from raiden_platform.db.states import ProcessingState, RecordingState, Verdict
from raiden_platform.db.status import parse_state
from raiden_platform.errors import UserError

PAGE_SIZE = 50
MAX_PAGE = 100_000
_TEXT = ("task", "teacher", "rig")
_YES_NO = {"yes": True, "no": False}


@dataclass(frozen=True, slots=True)
class ListView:
    query: EpisodeQuery
    page: int = 1

    @property
    def offset(self) -> int:
        return (self.page - 1) * PAGE_SIZE


def _day(name: str, value: str) -> date:
    try:
        return date.fromisoformat(value)
    except ValueError:
        raise UserError(f"{name} {value[:40]!r} is not a date (YYYY-MM-DD)") from None


def parse(params: Mapping[str, str]) -> ListView:
    """A ListView from URL parameters; UserError naming the parameter for a bad value. Empty
    values mean no filter (what an untouched form field sends)."""
    values = {k: v.strip() for k, v in params.items() if v.strip()}
    found: dict[str, object] = {name: values[name] for name in _TEXT if name in values}
    if "verdict" in values:
        try:
            found["verdict"] = Verdict(values["verdict"])
        except ValueError:
            raise UserError(f"unknown verdict {values['verdict'][:40]!r}") from None
    if "state" in values:
        try:
            found["state"] = parse_state(values["state"])
        except ValueError as exc:
            raise UserError(str(exc)) from None
    for name in ("since", "until"):
        if name in values:
            found[name] = _day(name, values[name])
    if "check" in values:
        found["failed_check"] = values["check"]
    for name in ("reviewed", "excluded"):
        if name in values:
            if values[name] not in _YES_NO:
                raise UserError(f"{name} must be yes or no, not {values[name][:20]!r}")
            found[name] = _YES_NO[values[name]]
    sort = values.get("sort", "recorded")
    if sort not in SORTS:
        raise UserError(f"unknown sort {sort[:40]!r} (one of: {', '.join(SORTS)})")
    order = values.get("order", "desc")
    if order not in ("asc", "desc"):
        raise UserError(f"order must be asc or desc, not {order[:20]!r}")
    try:
        page = int(values.get("page", "1"))
    except ValueError:
        raise UserError(f"page {values['page'][:20]!r} is not a number") from None
    if not 1 <= page <= MAX_PAGE:
        raise UserError(f"page must be 1..{MAX_PAGE}")
    query = EpisodeQuery(**found, sort=sort, descending=order == "desc")  # type: ignore[arg-type]
    return ListView(query, page)


def parse_string(text: str) -> ListView:
    """A ListView from a carried query string (the `list` parameter of an episode page)."""
    return parse(dict(parse_qsl(text, keep_blank_values=True)))


def to_params(view: ListView, **changes: object) -> dict[str, str]:
    """The URL parameters of `view` (defaults left out), with `changes` applied (None drops
    a parameter)."""
    q = view.query
    out: dict[str, str] = {}
    for name in _TEXT:
        if (value := getattr(q, name)) is not None:
            out[name] = value
    if q.verdict is not None:
        out["verdict"] = q.verdict.value
    if isinstance(q.state, ProcessingState | RecordingState):
        out["state"] = q.state.value
    for name in ("since", "until"):
        if (day := getattr(q, name)) is not None:
            out[name] = day.isoformat()
    if q.failed_check is not None:
        out["check"] = q.failed_check
    for name in ("reviewed", "excluded"):
        if (flag := getattr(q, name)) is not None:
            out[name] = "yes" if flag else "no"
    if q.sort != "recorded":
        out["sort"] = q.sort
    if not q.descending:
        out["order"] = "asc"
    if view.page != 1:
        out["page"] = str(view.page)
    for name, value in changes.items():
        if value is None:
            out.pop(name, None)
        else:
            out[name] = str(value)
    return out


def to_string(view: ListView, **changes: object) -> str:
    return urlencode(to_params(view, **changes))


def sort_link(view: ListView, column: str) -> str:
    """The list sorted by `column`; again on the same column flips the order."""
    q = view.query
    descending = not q.descending if q.sort == column else column in ("recorded", "started")
    return to_string(view, sort=None if column == "recorded" else column,
                     order=None if descending else "asc", page=None)  # fmt: skip
