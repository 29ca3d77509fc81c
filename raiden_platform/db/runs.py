"""`processing_runs` (one row per stage of processing an episode, with the Prefect flow-run
id) and the `validation_checks` of a validation run."""

from __future__ import annotations

import uuid
from collections.abc import Iterable
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from sqlalchemy import delete, select, update
from sqlalchemy.orm import Session

from raiden_platform.db.models import ProcessingRun, ValidationCheck
from raiden_platform.db.types import utcnow
from raiden_platform.errors import NotFoundError


class Stage(StrEnum):
    """The stages of `process-episode`, as named in `processing_runs.stage`."""

    CONVERT = "convert"
    ALIGN = "align"
    VALIDATE = "validate"
    UPLOAD = "upload"


class RunOutcome(StrEnum):
    RUNNING = "running"
    COMPLETED = "completed"
    SKIPPED = "skipped"  # nothing to do (output already up to date, objects already stored)
    FAILED = "failed"
    ABANDONED = "abandoned"  # its worker died; another worker took the episode over


@dataclass(frozen=True, slots=True)
class CheckRecord:
    name: str
    passed: bool
    severity: str
    measured_value: float | None
    threshold: float | None
    message: str


def start_run(
    session: Session,
    episode_id: uuid.UUID,
    stage: Stage,
    *,
    flow_run_id: str | None,
    converter_version: str | None,
    parameters: dict[str, Any] | None = None,
) -> int:
    run = ProcessingRun(
        episode_id=episode_id,
        stage=stage.value,
        flow_run_id=flow_run_id,
        converter_version=converter_version,
        parameters=parameters or {},
        outcome=RunOutcome.RUNNING.value,
    )
    session.add(run)
    session.flush()
    return run.id


def finish_run(
    session: Session,
    run_id: int,
    outcome: RunOutcome,
    *,
    error: str | None = None,
    parameters: dict[str, Any] | None = None,
) -> None:
    """Close a run. `parameters` are merged into the ones it started with."""
    run = session.get(ProcessingRun, run_id)
    if run is None:
        raise NotFoundError("processing run", str(run_id))
    run.outcome = outcome.value
    run.error = error
    run.finished_at = utcnow()
    if parameters:
        run.parameters = {**run.parameters, **parameters}
    session.flush()


def abandon_runs(session: Session, episode_id: uuid.UUID, reason: str) -> int:
    """Close every run of the episode still marked running (its worker is gone)."""
    result = session.execute(
        update(ProcessingRun)
        .where(
            ProcessingRun.episode_id == episode_id,
            ProcessingRun.outcome == RunOutcome.RUNNING.value,
        )
        .values(outcome=RunOutcome.ABANDONED.value, error=reason, finished_at=utcnow())
        .execution_options(synchronize_session=False)
    )
    return int(result.rowcount)  # type: ignore[attr-defined]


def runs_of(session: Session, episode_id: uuid.UUID) -> list[ProcessingRun]:
    return list(
        session.scalars(
            select(ProcessingRun)
            .where(ProcessingRun.episode_id == episode_id)
            .order_by(ProcessingRun.id)
        )
    )


def store_checks(
    session: Session, episode_id: uuid.UUID, run_id: int, checks: Iterable[CheckRecord]
) -> int:
    """Store one validation run's checks (replacing any stored for that run: a retried task
    writes them once)."""
    session.execute(delete(ValidationCheck).where(ValidationCheck.processing_run_id == run_id))
    rows = [
        ValidationCheck(
            episode_id=episode_id,
            processing_run_id=run_id,
            name=c.name,
            passed=c.passed,
            severity=c.severity,
            measured_value=c.measured_value,
            threshold=c.threshold,
            message=c.message,
        )
        for c in checks
    ]
    session.add_all(rows)
    session.flush()
    return len(rows)


def checks_of_run(session: Session, run_id: int) -> list[ValidationCheck]:
    return list(
        session.scalars(
            select(ValidationCheck)
            .where(ValidationCheck.processing_run_id == run_id)
            .order_by(ValidationCheck.id)
        )
    )
