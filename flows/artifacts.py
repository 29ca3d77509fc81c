"""Prefect artifacts per episode: a markdown summary, a table of the validation checks and a
link to where the episode is stored. Keys are `<kind>-<episode uuid>` (Prefect allows only
lower-case letters, digits and dashes), so each new run adds a version under the same key."""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field

from prefect.artifacts import create_link_artifact, create_markdown_artifact, create_table_artifact

from raiden_platform.db.processing import CheckRecord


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

    def markdown(self) -> str:
        lines = [f"# Episode {self.label}", "", f"`{self.episode_id}`: **{self.outcome}**"]
        if self.detail:
            lines += ["", self.detail]
        facts = [
            ("frames", self.frames), ("cameras", ", ".join(self.cameras) or None),
            ("converter", self.converter_version), ("conversion key", self.conversion_key),
            ("stored at", self.uri),
            ("checks", f"{self.checks_passed} passed, {len(self.checks_failed)} failed"
                       + (f" ({', '.join(self.checks_failed)})" if self.checks_failed else "")),
        ]  # fmt: skip
        if self.uploaded is not None:
            sent, skipped, sent_bytes = self.uploaded
            facts.append(("objects", f"{sent} sent ({sent_bytes / 1e6:.1f} MB), "
                                     f"{skipped} already stored"))  # fmt: skip
        lines += ["", "| | |", "|---|---|"]
        lines += [f"| {name} | {value} |" for name, value in facts if value is not None]
        if self.stage_seconds:
            lines += ["", "| stage | seconds |", "|---|---|"]
            lines += [f"| {stage} | {s:.2f} |" for stage, s in self.stage_seconds.items()]
        return "\n".join(lines) + "\n"


def publish_summary(summary: EpisodeSummary) -> None:
    create_markdown_artifact(key=artifact_key("episode", summary.episode_id),
                             markdown=summary.markdown(),
                             description=f"processing of {summary.label}")  # fmt: skip


def publish_checks(episode_id: uuid.UUID, label: str, checks: Sequence[CheckRecord]) -> None:
    rows = [{"check": c.name, "passed": c.passed, "severity": c.severity,
             "measured": c.measured_value, "threshold": c.threshold, "message": c.message}
            for c in checks]  # fmt: skip
    create_table_artifact(table=rows, key=artifact_key("checks", episode_id),
                          description=f"validation checks of {label}")  # fmt: skip


def publish_location(episode_id: uuid.UUID, label: str, uri: str) -> None:
    create_link_artifact(link=uri, link_text=uri, key=artifact_key("location", episode_id),
                         description=f"where {label} is stored (raw/ and processed/)")  # fmt: skip
