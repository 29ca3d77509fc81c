"""`raiden convert`: conversion and validation on this machine, without Prefect or a database.

It works on the files only: raw episodes under <data_dir>/raw become processed episodes
under <data_dir>/processed, and the checks are printed. `raiden process` does the same
through the processing flow, which also records states in the database and uploads.
"""

from __future__ import annotations

import contextlib
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    Task,
    TextColumn,
    TimeRemainingColumn,
)
from rich.text import Text

from raiden_platform.cli.output import info, stderr, stdout, table
from raiden_platform.cli.state import CliState
from raiden_platform.episode import (
    MANIFEST_FILE,
    METADATA_FILE,
    PROCESSED_DIR,
    RAW_DIR,
    episode_dir,
    existing_indices,
)
from raiden_platform.errors import EpisodeDataError, UserError
from raiden_platform.settings import Settings

if TYPE_CHECKING:  # conversion loads OpenCV and the camera SDKs: only when converting
    from raiden_platform.conversion.pipeline import ConversionResult
    from raiden_platform.conversion.validation import ValidationReport

logger = logging.getLogger(__name__)


class FramesPerSecondColumn(ProgressColumn):
    def render(self, task: Task) -> Text:
        return Text(f"{task.speed:.0f} frames/s" if task.speed else "")


@dataclass
class _Outcome:
    name: str
    result: ConversionResult | None = None
    report: ValidationReport | None = None
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None and self.report is not None and self.report.passed


def _committed(data_dir: Path, task: str) -> list[Path]:
    return [
        episode_dir(data_dir, task, index)
        for index in existing_indices(data_dir, task)
        if (episode_dir(data_dir, task, index) / MANIFEST_FILE).is_file()
    ]


def _tasks(data_dir: Path) -> list[str]:
    root = data_dir / RAW_DIR
    return sorted(p.name for p in root.iterdir() if p.is_dir()) if root.is_dir() else []


def _from_reference(data_dir: Path, reference: str) -> Path:
    """`task/index` (e.g. pick_cube/3 or pick_cube/0003) or a raw episode directory."""
    as_path = Path(reference)
    if (as_path / METADATA_FILE).is_file():
        return as_path.resolve()
    task, _, index = reference.partition("/")
    if index.isdigit():
        path = episode_dir(data_dir, task, int(index))
        if path.is_dir():
            return path
    raise UserError(
        f"no raw episode {reference!r}: give task/index (see `raiden status`) or an episode "
        f"directory under {data_dir / RAW_DIR}"
    )


def select_raw_episodes(
    data_dir: Path, references: list[str], task: str | None, every: bool
) -> list[Path]:
    if sum((bool(references), task is not None, every)) != 1:
        raise UserError("name episodes, or give --task T, or --all (exactly one of them)")
    if references:
        return [_from_reference(data_dir, r) for r in references]
    tasks = _tasks(data_dir) if every else [str(task)]
    found = [path for name in tasks for path in _committed(data_dir, name)]
    if not found:
        where = data_dir / RAW_DIR / (task or "")
        raise UserError(f"no committed raw episodes under {where}")
    return found


def processed_dir_for(data_dir: Path, raw_dir: Path) -> Path:
    return data_dir / PROCESSED_DIR / raw_dir.parent.name / raw_dir.name


def _expected_frames(raw_dir: Path) -> int:
    """The frames the cameras will deliver, for the progress bar: what the recorder counted
    (in the metadata), else (an episode imported from upstream, whose metadata counts none)
    each RealSense container's own count, or the camera's rate over the episode's duration.
    Read through the conversion's own adapter, so both layouts are one path."""
    from raiden_platform.conversion.inputs import load_raw_episode
    from raiden_platform.conversion.readers.realsense_reader import (
        COUNTED_SUFFIXES,
        count_container_frames,
    )

    try:
        raw = load_raw_episode(raw_dir)
    except (EpisodeDataError, OSError):
        return 1  # the conversion says what is wrong with it
    metadata = raw.metadata
    if metadata.camera_frames:
        return sum(metadata.camera_frames.values()) or 1
    total = 0
    for camera, path in raw.camera_files.items():
        fps = metadata.camera_fps_by_camera.get(camera, metadata.camera_fps)
        estimate = round(metadata.duration_s * fps)
        if path.suffix in COUNTED_SUFFIXES:
            # An unindexed bag keeps the estimate; the conversion reports the damage.
            with contextlib.suppress(EpisodeDataError):
                estimate = count_container_frames(path).get("color", estimate)
        total += estimate
    return total or 1


def _convert_one(
    raw_dir: Path, settings: Settings, reconvert: bool, progress: Progress
) -> _Outcome:
    name = f"{raw_dir.parent.name}/{raw_dir.name}"
    outcome = _Outcome(name)
    bar = progress.add_task(name, total=_expected_frames(raw_dir))
    done: dict[str, int] = {}

    def report(camera: str, frames: int) -> None:
        done[camera] = frames
        progress.update(bar, completed=sum(done.values()))

    from raiden_platform.conversion.pipeline import convert_episode
    from raiden_platform.conversion.validation import validate_episode

    output_dir = processed_dir_for(settings.data_dir, raw_dir)
    try:
        outcome.result = convert_episode(
            raw_dir, output_dir, settings.conversion_options(), force=reconvert, progress=report
        )
        progress.update(bar, completed=progress.tasks[bar].total)
        outcome.report = validate_episode(raw_dir, output_dir, settings.validation)
    except EpisodeDataError as exc:
        outcome.error = str(exc)
        logger.debug("conversion of %s failed", name, exc_info=True)
    return outcome


def _checks_cell(report: ValidationReport | None) -> str:
    if report is None:
        return "-"
    passed = sum(1 for c in report.checks if c.passed)
    blocking = len(report.blocking)
    text = f"{passed}/{len(report.checks)} passed"
    return text + (f", {blocking} blocking" if blocking else "")


def _summary(outcomes: list[_Outcome], seconds: float) -> None:
    rows = []
    for o in outcomes:
        r = o.result
        state = "failed" if o.error else ("up to date" if r and r.skipped else "converted")
        checks = _checks_cell(o.report)
        rate = f"{r.frames / r.seconds:.0f}" if r and not r.skipped and r.seconds else "-"
        rows.append([o.name, state, r.frames if r else "-", rate, checks, o.error or ""])
    stdout.print(
        table(None, ["episode", "result", "frames", "grid frames/s", "checks", "error"], rows)
    )
    failing = [(o.name, c) for o in outcomes if o.report for c in o.report.checks if not c.passed]
    if failing:
        stdout.print(
            table(
                "Checks that did not pass",
                ["episode", "check", "severity", "measured", "threshold", "message"],
                [
                    [n, c.name, c.severity, c.measured_value, c.threshold, c.message]
                    for n, c in failing
                ],
            )
        )
    converted = sum(1 for o in outcomes if o.ok)
    info(f"{converted} of {len(outcomes)} episodes converted and valid in {seconds:.1f} s")


def convert(
    ctx: typer.Context,
    episodes: Annotated[
        list[str] | None,
        typer.Argument(help="Episodes as task/index (pick_cube/3) or raw episode directories."),
    ] = None,
    task: Annotated[
        str | None, typer.Option("--task", "-t", help="Every episode of a task.")
    ] = None,
    every: Annotated[bool, typer.Option("--all", help="Every committed raw episode.")] = False,
    reconvert: Annotated[
        bool, typer.Option("--reconvert", help="Convert again even when the output is current.")
    ] = False,
) -> None:
    """Convert raw episodes to PNG frames, depth maps and aligned joints, then validate them.

    Outputs go to <data_dir>/processed/<task>/<index>/ (see docs/conversion.md for the layout). An
    output that is already current (same raw data, converter version and parameters) is left
    alone. A bad episode fails with one line naming the file; the others go on. Works on the
    files only: `raiden process` also records states in the database and uploads.
    """
    cli: CliState = ctx.obj
    settings = cli.settings
    raw_dirs = select_raw_episodes(settings.data_dir, episodes or [], task, every)
    started = time.perf_counter()
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        FramesPerSecondColumn(),
        TimeRemainingColumn(),
    )
    outcomes = []
    with Progress(*columns, console=stderr, transient=False) as progress:
        for raw_dir in raw_dirs:
            outcomes.append(_convert_one(raw_dir, settings, reconvert, progress))
    _summary(outcomes, time.perf_counter() - started)
    if not all(o.ok for o in outcomes):
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    app.command("convert")(convert)
