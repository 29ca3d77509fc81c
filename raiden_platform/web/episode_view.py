"""Everything the episode page shows, gathered from SQL and the processed files."""

from __future__ import annotations

import io
import json
import logging
import re
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from markupsafe import Markup
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from raiden_platform.conversion import layout
from raiden_platform.db import reviews, runs
from raiden_platform.db.models import Episode, ProcessingRun, ValidationCheck
from raiden_platform.db.states import RecordingState
from raiden_platform.errors import InvalidNameError, NotFoundError, StorageError
from raiden_platform.web import images, plots
from raiden_platform.web.processed import ProcessedFiles, ProcessedLocation

logger = logging.getLogger(__name__)

STRIP_FRAMES = 8
MAX_DEPTH_RANGES = 4096
_CAMERA_NAME = re.compile(r"[A-Za-z0-9_.-]{1,64}")


def safe_camera(name: object) -> str | None:
    """A camera name usable in a URL and a path segment, or None."""
    if isinstance(name, str) and _CAMERA_NAME.fullmatch(name) and not name.startswith("."):
        return name
    return None


@dataclass(frozen=True, slots=True)
class SyncStats:
    mean_ms: float
    p99_ms: float
    max_ms: float
    missing: int | None
    duplicates: int | None


@dataclass
class CameraView:
    name: str
    strip: list[int]  # frame numbers shown as thumbnails
    depth: images.DepthRange | None
    legend: Markup | None
    sync: SyncStats | None
    sync_plot: Markup | None


@dataclass
class EpisodeView:
    episode: Episode
    location: ProcessedLocation
    frames: int = 0
    cameras: list[CameraView] = field(default_factory=list)
    joint_plots: list[Markup] = field(default_factory=list)
    checks: list[ValidationCheck] = field(default_factory=list)
    checks_run: int | None = None
    runs: list[ProcessingRun] = field(default_factory=list)
    history: list[reviews.ReviewEntry] = field(default_factory=list)
    problem: str | None = None  # why the processed part cannot be shown
    metadata: dict[str, Any] = field(default_factory=dict)
    raw_dir: Path | None = None

    @property
    def keep_ranges_text(self) -> str:
        ranges = reviews.stored_ranges(self.episode.keep_ranges)
        return "" if ranges is None else reviews.format_keep_ranges(ranges)


def latest_checks(
    session: Session, episode_id: uuid.UUID
) -> tuple[int | None, list[ValidationCheck]]:
    """The checks of the episode's latest validation run (the run `failed_checks` counts).
    Both queries name the episode, so both walk the (episode_id, processing_run_id) index:
    selecting by run alone scanned every check (36 ms of CPU at 100,000 episodes)."""
    of_episode = ValidationCheck.episode_id == episode_id
    run_id = session.scalar(select(func.max(ValidationCheck.processing_run_id)).where(of_episode))
    if run_id is None:
        return None, []
    checks = session.scalars(
        select(ValidationCheck)
        .where(of_episode, ValidationCheck.processing_run_id == run_id)
        .order_by(ValidationCheck.id)
    )
    return run_id, list(checks)


def load(
    session: Session,
    files: ProcessedFiles,
    episode: Episode,
    depth_ranges: dict[tuple[str, ...], images.DepthRange] | None = None,
) -> EpisodeView:
    """The page's model. `depth_ranges` keeps each camera's colour scale between views (its
    frame decode is the page's largest cost), keyed by the processed output it came from."""
    where = files.locate(session, episode.id, episode.processed_path)
    view = EpisodeView(episode, where)
    view.checks_run, view.checks = latest_checks(session, episode.id)
    view.runs = runs.runs_of(session, episode.id)
    view.history = reviews.history(session, episode.id)
    raw = files.data_dir / episode.raw_path
    view.raw_dir = raw if files.inside(raw) is not None else None
    if episode.processed_path is None and not where.in_store:
        recording = episode.recording_state
        view.problem = (
            f"not processed yet (processing state {episode.processing_state.value})"
            if recording is RecordingState.RECORDED
            else f"{recording.value}: never processed, so there are no frames or plots to show"
        )
        return view
    if not where.available:
        view.problem = (
            f"the processed files are gone: {episode.processed_path} is not in the data dir "
            f"{files.data_dir} and the object store holds none of them"
        )
        return view
    try:
        _load_files(session, files, view, {} if depth_ranges is None else depth_ranges)
    except (NotFoundError, InvalidNameError, StorageError, ValueError, KeyError, OSError) as exc:
        logger.warning("episode %s: processed files unreadable: %s", episode.id, exc)
        view.problem = f"the processed files cannot be read ({where.source}): {exc}"
        view.cameras, view.joint_plots, view.frames = [], [], 0
    return view


def _load_files(
    session: Session,
    files: ProcessedFiles,
    view: EpisodeView,
    depth_ranges: dict[tuple[str, ...], images.DepthRange],
) -> None:
    where = view.location
    metadata = json.loads(files.read(session, where, layout.METADATA_FILE))
    if not isinstance(metadata, dict):
        raise ValueError(f"{layout.METADATA_FILE} is not a JSON object")
    view.metadata = metadata
    with np.load(io.BytesIO(files.read(session, where, layout.LOWDIM_FILE)),
                 allow_pickle=False) as lowdim:  # fmt: skip
        arrays = {key: lowdim[key] for key in lowdim.files}
    grid = arrays[layout.GRID_KEY].astype(np.int64)
    view.frames = len(grid)
    if view.frames == 0:
        raise ValueError("the episode has no frames")
    if layout.JOINTS_KEY in arrays:
        view.joint_plots = plots.joint_panels(grid, arrays[layout.JOINTS_KEY],
                                              arrays.get(layout.JOINTS_CMD_KEY))  # fmt: skip
    sync_stats = metadata.get("sync", {}).get("cameras", {})
    names = metadata.get("cameras") or view.episode.cameras
    for name in (safe_camera(n) for n in names):
        if name is None:
            continue
        error = arrays.get(layout.SYNC_ERROR_PREFIX + name)
        view.cameras.append(
            _camera(session, files, view, name, grid, error, sync_stats.get(name, {}),
                    depth_ranges)
        )  # fmt: skip  # fmt: skip


def strip_frames(frames: int, count: int = STRIP_FRAMES) -> list[int]:
    return sorted({round(i * (frames - 1) / max(count - 1, 1)) for i in range(min(count, frames))})


def _camera(
    session: Session,
    files: ProcessedFiles,
    view: EpisodeView,
    name: str,
    grid: np.ndarray,
    error: np.ndarray | None,
    stats: dict[str, Any],
    depth_ranges: dict[tuple[str, ...], images.DepthRange],
) -> CameraView:
    depth = legend = None
    middle = layout.frame_file(view.frames // 2)
    episode = view.episode
    key = (str(episode.id), name, str(episode.processed_path), str(episode.converter_version),
           str(view.frames), view.location.source)  # fmt: skip
    try:
        depth = depth_ranges.get(key)
        if depth is None:
            png = files.read(session, view.location, f"{layout.DEPTH_DIR}/{name}/{middle}")
            depth = depth_ranges[key] = images.depth_range(png)
            _evict(depth_ranges)
        legend = images.legend_svg(depth, name)
    except NotFoundError:
        pass  # a colour-only camera
    sync = plot = None
    if error is not None and len(error) == len(grid):
        magnitude = np.abs(error.astype(np.float64)) / 1e6
        sync = SyncStats(
            float(magnitude.mean()),
            float(np.percentile(magnitude, 99)),
            float(magnitude.max()),
            stats.get("missing"),
            stats.get("duplicates"),
        )
        plot = plots.sync_panel(name, grid, error)
    return CameraView(name, strip_frames(view.frames), depth, legend, sync, plot)


def _evict(depth_ranges: dict[tuple[str, ...], images.DepthRange]) -> None:
    """Drop the oldest scales past MAX_DEPTH_RANGES. Pages are built on several threads: a
    key another thread dropped first is simply gone."""
    while len(depth_ranges) > MAX_DEPTH_RANGES:
        try:
            depth_ranges.pop(next(iter(depth_ranges)), None)
        except (RuntimeError, StopIteration):  # changed under us; the next page trims it
            return
