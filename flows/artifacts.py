"""Prefect artifacts per episode: a markdown summary, a table of the validation checks and a
link to where the episode is stored. Keys are `<kind>-<episode uuid>` (Prefect allows only
lower-case letters, digits and dashes), so each new run adds a version under the same key.

Written through a client closed after each call, in the formats of Prefect's own
`create_*_artifact` helpers (which in 3.9 leave their sync client's socket open)."""

from __future__ import annotations

import json
import math
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from prefect.client.orchestration import get_client
from prefect.client.schemas.actions import ArtifactCreate
from prefect.runtime import flow_run, task_run

from raiden_platform.db.runs import CheckRecord


def artifact_key(kind: str, episode_id: uuid.UUID) -> str:
    return f"{kind}-{episode_id}"


@dataclass
class EpisodeSummary:
    episode_id: uuid.UUID
    label: str
    outcome: str  # the processing state it ended in, or "skipped"
    detail: str = ""
    frames: int | None = None
    cameras: Sequence[str] = ()
    conversion_key: str | None = None
    converter_version: str | None = None
    uri: str | None = None
    checks_passed: int = 0
    checks_failed: list[str] = field(default_factory=list)
    stage_seconds: dict[str, float] = field(default_factory=dict)
    uploaded: tuple[int, int, int] | None = None  # sent, skipped, bytes sent
    web_url: str | None = None  # RAIDEN_WEB_URL: the summary links to the episode's page

    @property
    def review_link(self) -> str | None:
        if not self.web_url:
            return None
        url = f"{self.web_url.rstrip('/')}/episodes/{self.episode_id}"
        return f"[review {self.label} in the console]({url})"

    def markdown(self) -> str:
        lines = [f"# Episode {self.label}", "", f"`{self.episode_id}`: **{self.outcome}**"]
        if self.detail:
            lines += ["", self.detail]
        facts = [
            ("frames", self.frames),
            ("cameras", ", ".join(self.cameras) or None),
            ("converter", self.converter_version),
            ("conversion key", self.conversion_key),
            ("stored at", self.uri),
            ("review", self.review_link),
            (
                "checks",
                f"{self.checks_passed} passed, {len(self.checks_failed)} failed"
                + (f" ({', '.join(self.checks_failed)})" if self.checks_failed else ""),
            ),
        ]
        if self.uploaded is not None:
            sent, skipped, sent_bytes = self.uploaded
            facts.append(
                ("objects", f"{sent} sent ({sent_bytes / 1e6:.1f} MB), {skipped} already stored")
            )
        lines += ["", "| | |", "|---|---|"]
        lines += [f"| {name} | {value} |" for name, value in facts if value is not None]
        if self.stage_seconds:
            lines += ["", "| stage | seconds |", "|---|---|"]
            lines += [f"| {stage} | {s:.2f} |" for stage, s in self.stage_seconds.items()]
        return "\n".join(lines) + "\n"


def _json_safe(value: Any) -> Any:
    return None if isinstance(value, float) and not math.isfinite(value) else value


def _create(kind: str, key: str, data: str, description: str) -> None:
    run_id, task_id = flow_run.get_id(), task_run.get_id()
    artifact = ArtifactCreate(
        type=kind,
        key=key,
        data=data,
        description=description,
        flow_run_id=uuid.UUID(run_id) if run_id else None,
        task_run_id=uuid.UUID(task_id) if task_id else None,
    )
    with get_client(sync_client=True) as client:
        client.create_artifact(artifact=artifact)


def publish_summary(summary: EpisodeSummary) -> None:
    key = artifact_key("episode", summary.episode_id)
    _create("markdown", key, summary.markdown(), f"processing of {summary.label}")


def publish_checks(episode_id: uuid.UUID, label: str, checks: Sequence[CheckRecord]) -> None:
    rows = [
        {
            "check": c.name,
            "passed": c.passed,
            "severity": c.severity,
            "measured": _json_safe(c.measured_value),
            "threshold": _json_safe(c.threshold),
            "message": c.message,
        }
        for c in checks
    ]
    key = artifact_key("checks", episode_id)
    _create("table", key, json.dumps(rows), f"validation checks of {label}")


def publish_location(episode_id: uuid.UUID, label: str, uri: str) -> None:
    key = artifact_key("location", episode_id)
    _create("markdown", key, f"[{uri}]({uri})", f"where {label} is stored (raw/ and processed/)")
