"""Datasets: a name, a selection of episodes, and how to export them. Which episodes a
selection matches is decided in one place, `select_episodes`, which also applies review's
curation (`raiden_platform.db.reviews`): an episode excluded in review is never selected, not
even by an explicit include, and its keep-ranges travel with it to the export.

The releases built from a dataset are in `releases`.
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

from sqlalchemy import and_, false, func, or_, select, true
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from raiden_platform.db.catalog import validate_slug
from raiden_platform.db.models import (
    Dataset,
    DatasetRelease,
    Episode,
    ProcessingRun,
    Rig,
    Task,
    Teacher,
)
from raiden_platform.db.reviews import KeepRanges, stored_ranges
from raiden_platform.db.states import ProcessingState, RecordingState, Verdict
from raiden_platform.errors import AlreadyExistsError, NotFoundError, UserError

ALIGN_STAGE = "align"  # the stage run whose parameters carry the conversion key


@dataclass(frozen=True, slots=True)
class Selection:
    """Which episodes a dataset holds. Every filter that is set must match; `include` adds
    episodes whatever the filters say, `exclude` removes them. Only episodes that are
    recorded and uploaded (converted, validated, stored) and not excluded in review are ever
    selected."""

    tasks: tuple[str, ...] = ()
    verdict: Verdict | None = Verdict.SUCCESS  # None: any verdict
    teachers: tuple[str, ...] = ()
    rigs: tuple[str, ...] = ()
    since: datetime | None = None  # started at or after
    until: datetime | None = None  # started before
    include: tuple[uuid.UUID, ...] = ()
    exclude: tuple[uuid.UUID, ...] = ()

    def to_json(self) -> dict[str, Any]:
        return {
            "tasks": list(self.tasks),
            "verdict": self.verdict.value if self.verdict else None,
            "teachers": list(self.teachers),
            "rigs": list(self.rigs),
            "since": self.since.isoformat() if self.since else None,
            "until": self.until.isoformat() if self.until else None,
            "include": [str(e) for e in self.include],
            "exclude": [str(e) for e in self.exclude],
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Selection:
        def when(value: str | None) -> datetime | None:
            return datetime.fromisoformat(value) if value else None

        verdict = data.get("verdict")
        return cls(
            tasks=tuple(data.get("tasks", ())),
            verdict=Verdict(verdict) if verdict else None,
            teachers=tuple(data.get("teachers", ())),
            rigs=tuple(data.get("rigs", ())),
            since=when(data.get("since")),
            until=when(data.get("until")),
            include=tuple(uuid.UUID(e) for e in data.get("include", ())),
            exclude=tuple(uuid.UUID(e) for e in data.get("exclude", ())),
        )

    def describe(self) -> str:
        parts = [f"task {','.join(self.tasks)}" if self.tasks else "every task"]
        parts.append(f"verdict {self.verdict.value}" if self.verdict else "any verdict")
        if self.teachers:
            parts.append(f"teacher {','.join(self.teachers)}")
        if self.rigs:
            parts.append(f"rig {','.join(self.rigs)}")
        if self.since:
            parts.append(f"since {self.since.isoformat()}")
        if self.until:
            parts.append(f"until {self.until.isoformat()}")
        if self.include:
            parts.append(f"{len(self.include)} included")
        if self.exclude:
            parts.append(f"{len(self.exclude)} excluded")
        return ", ".join(parts)


@dataclass(frozen=True, slots=True)
class SelectedEpisode:
    """An episode a selection matched, with the conversion its processed files are and the
    frames review keeps of it (`keep_ranges`, None: every frame)."""

    episode_id: uuid.UUID
    task: str
    instruction: str
    index: int
    rig: str
    processed_path: str
    conversion_key: str
    started_at: datetime | None = field(default=None, compare=False)
    keep_ranges: KeepRanges | None = None

    @property
    def label(self) -> str:
        return f"{self.task}/{self.index:04d}"


def create_dataset(
    session: Session,
    name: str,
    selection: Selection,
    *,
    description: str = "",
    export_options: dict[str, Any] | None = None,
) -> Dataset:
    validate_slug(name, "dataset")
    for task in selection.tasks:
        if session.scalar(select(Task.id).where(Task.name == task)) is None:
            raise NotFoundError("task", task, "see `raiden task list`")
    dataset = Dataset(
        name=name,
        description=description,
        selection=selection.to_json(),
        export_options=export_options or {},
    )
    try:
        with session.begin_nested():
            session.add(dataset)
    except IntegrityError:
        raise AlreadyExistsError("dataset", name) from None
    return dataset


def get_dataset(session: Session, name: str) -> Dataset:
    dataset = session.scalar(select(Dataset).where(Dataset.name == name))
    if dataset is None:
        raise NotFoundError("dataset", name, "see `raiden dataset list`")
    return dataset


@dataclass(frozen=True, slots=True)
class DatasetSummary:
    name: str
    description: str
    selection: str
    releases: int
    latest_version: int | None
    latest_state: str | None
    latest_episodes: int | None
    latest_frames: int | None


def list_datasets(session: Session) -> list[DatasetSummary]:
    summaries = []
    for dataset in session.scalars(select(Dataset).order_by(Dataset.name)):
        latest = session.scalar(
            select(DatasetRelease)
            .where(DatasetRelease.dataset_id == dataset.id)
            .order_by(DatasetRelease.version.desc())
            .limit(1)
        )
        count = session.scalar(select(func.count()).where(DatasetRelease.dataset_id == dataset.id))
        summaries.append(
            DatasetSummary(
                dataset.name,
                dataset.description,
                Selection.from_json(dataset.selection).describe(),
                int(count or 0),
                latest.version if latest else None,
                latest.state if latest else None,
                latest.episode_count if latest else None,
                latest.frame_count if latest else None,
            )
        )
    return summaries


def select_episodes(session: Session, selection: Selection) -> list[SelectedEpisode]:
    """The episodes `selection` matches now, in release order (start time, then UUID), each
    with the conversion key of its processed files. The one place the rule lives."""
    ready = (
        Episode.recording_state == RecordingState.RECORDED,
        Episode.processing_state == ProcessingState.UPLOADED,
        Episode.processed_path.is_not(None),
        Episode.excluded.is_(false()),  # review's exclusion wins over `include`
    )
    filters: list[Any] = []
    if selection.tasks:
        filters.append(Task.name.in_(selection.tasks))
    if selection.verdict is not None:
        filters.append(Episode.verdict == selection.verdict)
    if selection.teachers:
        filters.append(Teacher.name.in_(selection.teachers))
    if selection.rigs:
        filters.append(Rig.name.in_(selection.rigs))
    if selection.since is not None:
        filters.append(Episode.started_at >= selection.since)
    if selection.until is not None:
        filters.append(Episode.started_at < selection.until)
    matched: Any = and_(true(), *filters)
    if selection.include:
        matched = or_(Episode.id.in_(selection.include), matched)
    query = (
        select(
            Episode.id,
            Task.name,
            Task.instruction,
            Episode.episode_index,
            Rig.name,
            Episode.processed_path,
            Episode.started_at,
            Episode.keep_ranges,
        )
        .join(Task, Task.id == Episode.task_id)
        .join(Teacher, Teacher.id == Episode.teacher_id)
        .join(Rig, Rig.id == Episode.rig_id)
        .where(*ready, matched)
        .order_by(Episode.started_at, Episode.id)
    )
    if selection.exclude:
        query = query.where(Episode.id.not_in(selection.exclude))
    rows = session.execute(query).all()
    keys = conversion_keys(session, [row[0] for row in rows])
    selected = []
    for episode_id, task, instruction, index, rig, path, started, keep in rows:
        key = keys.get(episode_id)
        if key is None or path is None:  # no conversion key recorded: not exportable
            continue
        selected.append(
            SelectedEpisode(
                episode_id, task, instruction, index, rig, path, key, started, stored_ranges(keep)
            )
        )
    return selected


def conversion_keys(session: Session, episode_ids: list[uuid.UUID]) -> dict[uuid.UUID, str]:
    """The conversion key of each episode's current processed files: the one its latest
    finished align stage recorded."""
    keys: dict[uuid.UUID, str] = {}
    for start in range(0, len(episode_ids), 500):
        batch = episode_ids[start : start + 500]
        runs = session.execute(
            select(ProcessingRun.episode_id, ProcessingRun.parameters)
            .where(
                ProcessingRun.episode_id.in_(batch),
                ProcessingRun.stage == ALIGN_STAGE,
                ProcessingRun.outcome.in_(("completed", "skipped")),
            )
            .order_by(ProcessingRun.id)
        )
        for row in runs:
            key = (row.parameters or {}).get("conversion_key")
            if isinstance(key, str):
                keys[row.episode_id] = key  # later runs overwrite earlier ones
    return keys


def require_selection(dataset: Dataset, selected: list[SelectedEpisode]) -> None:
    if not selected:
        selection = Selection.from_json(dataset.selection)
        raise UserError(
            f"dataset {dataset.name!r}: no uploaded episode matches its selection "
            f"({selection.describe()}); see `raiden status --state uploaded`"
        )
