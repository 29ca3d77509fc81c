"""`raiden dataset verify`: checks any LeRobot v3.0 directory (ours or not) with pyarrow and
PyAV only, no lerobot and no torch.

- info.json is v3.0 with an integer fps, and its totals equal the episodes table;
- `episode_index` runs 0..N-1 and the row ranges are contiguous, each `length` long;
- every episode's range resolves to exactly `length` rows in the data file the episodes
  table names, with that `episode_index`, `frame_index` 0..length-1, `timestamp` equal to
  frame_index/fps within 1e-4 s, and task indices that exist in tasks.parquet;
- every row of every data file belongs to one episode (nothing unaccounted for);
- per episode and video key, the decoded frames inside [from_timestamp, to_timestamp) number
  exactly `length`, one every 1/fps; codec and pixel format equal the feature's info;
- stats.json has every numeric feature with min, max, mean, std, count and the quantiles, in
  the shapes LeRobot uses;
- for our own releases (meta/raiden.json), `verify_media.check_against_processed` compares
  decoded depth with the processed PNGs and RGB by PSNR, and `manifest` checks every file's
  size and SHA-256 against manifest.json.

Incremental (`deep=` the positions to check in depth, the rest trusted because their
export passed these checks in a published release): every check above still runs on every
episode except that the frames of the trusted episodes are counted by demuxing their packets
instead of decoding them, and only the given episodes are compared with the PNGs. Appending
one episode to a long release then decodes one episode, not the release.
"""

from __future__ import annotations

import json
from collections.abc import Collection, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from raiden_platform.atomic_files import sha256_file
from raiden_platform.datasets import lerobot_layout as lay
from raiden_platform.datasets.stats import STAT_KEYS
from raiden_platform.datasets.video import decoded_pts, decoded_pts_between, packet_pts, probe
from raiden_platform.errors import DatasetError

TOLERANCE_S = lay.TIMESTAMP_TOLERANCE_S
_SHOWN = 3


@dataclass
class Check:
    name: str
    passed: bool
    detail: str


@dataclass
class Report:
    root: Path
    checks: list[Check] = field(default_factory=list)
    episodes: int = 0
    frames: int = 0
    #: What the checks relied on (e.g. how many episodes their exports verified): said, not
    #: checked, so never a check that cannot fail.
    notes: list[str] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    def first_failure(self) -> str | None:
        """`<check>: <detail>` of the first failed check (None: every check passed)."""
        failed = self.failed()
        return f"{failed[0].name}: {failed[0].detail}" if failed else None

    def add(self, name: str, problems: list[str], ok: str) -> None:
        shown = "; ".join(problems[:_SHOWN])
        more = f" (and {len(problems) - _SHOWN} more)" if len(problems) > _SHOWN else ""
        self.checks.append(Check(name, not problems, shown + more if problems else ok))

    def failed(self) -> list[Check]:
        return [c for c in self.checks if not c.passed]


def _read_info(root: Path) -> dict[str, Any]:
    path = root / lay.INFO_PATH
    if not path.is_file():
        raise DatasetError(f"{root}: no {lay.INFO_PATH}: not a LeRobot dataset directory")
    try:
        info: dict[str, Any] = json.loads(path.read_text())
    except ValueError as exc:
        raise DatasetError(f"{path}: not JSON ({exc})") from None
    return info


def _parquet_files(directory: Path) -> list[Path]:
    return sorted(directory.glob("*/*.parquet"))


def _episodes_table(root: Path) -> pa.Table:
    files = _parquet_files(root / lay.EPISODES_DIR)
    if not files:
        raise DatasetError(f"{root}: no episodes table under {lay.EPISODES_DIR}/")
    tables = [pq.read_table(f) for f in files]
    return pa.concat_tables(tables, promote_options="permissive")


def _check_info(report: Report, info: dict[str, Any], episodes: list[dict[str, Any]]) -> None:
    problems = []
    if info.get("codebase_version") != lay.CODEBASE_VERSION:
        problems.append(f"codebase_version is {info.get('codebase_version')!r}, not 'v3.0'")
    fps = info.get("fps")
    if not isinstance(fps, int) or fps <= 0:
        problems.append(f"fps is {fps!r}, not a positive integer")
    for name in ("features", "data_path", "total_episodes", "total_frames", "total_tasks"):
        if name not in info:
            problems.append(f"no {name!r}")
    if info.get("total_episodes") != len(episodes):
        problems.append(
            f"total_episodes {info.get('total_episodes')} but the episodes "
            f"table has {len(episodes)} rows"
        )
    frames = sum(int(e["length"]) for e in episodes)
    if info.get("total_frames") != frames:
        problems.append(f"total_frames {info.get('total_frames')} but the episodes sum to {frames}")
    report.add("info_totals", problems, f"v3.0, {len(episodes)} episodes, {frames} frames")


def _check_ranges(report: Report, episodes: list[dict[str, Any]]) -> None:
    problems = []
    expected_from = 0
    for position, episode in enumerate(episodes):
        if episode["episode_index"] != position:
            problems.append(f"row {position} has episode_index {episode['episode_index']}")
        start, stop = int(episode["dataset_from_index"]), int(episode["dataset_to_index"])
        if start != expected_from:
            problems.append(f"episode {position} starts at {start}, not {expected_from}")
        if stop - start != int(episode["length"]):
            problems.append(
                f"episode {position}: to - from = {stop - start}, length {episode['length']}"
            )
        expected_from = stop
    report.add("episode_ranges", problems, "episode_index contiguous, ranges contiguous")


def _data_columns(info: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in info["features"].items() if v.get("dtype") != "video"}


def _check_rows(
    report: Report,
    root: Path,
    info: dict[str, Any],
    episodes: list[dict[str, Any]],
    task_indices: set[int],
) -> None:
    fps = int(info["fps"])
    template = str(info.get("data_path") or lay.DATA_PATH)
    columns = _data_columns(info)
    problems: list[str] = []
    tables: dict[str, pa.Table] = {}
    claimed: dict[str, int] = {}
    for position, episode in enumerate(episodes):
        relative = template.format(
            chunk_index=int(episode["data/chunk_index"]), file_index=int(episode["data/file_index"])
        )
        if relative not in tables:
            if not (root / relative).is_file():
                problems.append(f"episode {position}: {relative} is missing")
                continue
            tables[relative] = pq.read_table(root / relative)
            missing = sorted(set(columns) - set(tables[relative].column_names))
            if missing:
                problems.append(f"{relative} lacks the columns {missing}")
        table = tables[relative]
        index = table.column("index").to_numpy()
        start, stop = int(episode["dataset_from_index"]), int(episode["dataset_to_index"])
        inside = (index >= start) & (index < stop)
        found = int(inside.sum())
        claimed[relative] = claimed.get(relative, 0) + found
        length = int(episode["length"])
        if found != length:
            problems.append(f"episode {position}: {found} rows in {relative}, length {length}")
            continue
        rows = table.filter(pa.array(inside)).sort_by("index")
        frame_index = rows.column("frame_index").to_numpy()
        if not np.array_equal(frame_index, np.arange(length)):
            problems.append(f"episode {position}: frame_index is not 0..{length - 1}")
        if not np.all(rows.column("episode_index").to_numpy() == position):
            problems.append(f"episode {position}: rows with another episode_index")
        timestamps = rows.column("timestamp").to_numpy().astype(np.float64)
        worst = float(np.max(np.abs(timestamps - frame_index / fps))) if length else 0.0
        if worst > TOLERANCE_S:
            problems.append(f"episode {position}: timestamp off frame_index/fps by {worst:.6f} s")
        unknown = set(rows.column("task_index").to_pylist()) - task_indices
        if unknown:
            problems.append(f"episode {position}: task_index {sorted(unknown)} not in tasks")
    for relative, table in tables.items():
        if claimed.get(relative, 0) != table.num_rows:
            problems.append(
                f"{relative} has {table.num_rows} rows, episodes claim {claimed.get(relative, 0)}"
            )
    report.add(
        "episode_rows",
        problems,
        f"{sum(int(e['length']) for e in episodes)} rows in {len(tables)} data file(s)",
    )


def _check_videos(
    report: Report,
    root: Path,
    info: dict[str, Any],
    episodes: list[dict[str, Any]],
    deep: Collection[int] | None = None,
) -> None:
    """Frame counts and spacing per episode and key; `deep`: the episodes whose frames are
    decoded (the others' are counted by packet), None: every frame of every file decoded."""
    video_keys = [k for k, v in info["features"].items() if v.get("dtype") == "video"]
    if not video_keys:
        return
    fps = int(info["fps"])
    template = str(info.get("video_path") or lay.VIDEO_PATH)
    problems: list[str] = []
    formats: list[str] = []
    decoded = counted = 0
    for key in video_keys:
        declared = info["features"][key].get("info") or {}
        cache: dict[str, list[float]] = {}
        for position, episode in enumerate(episodes):
            relative = template.format(
                video_key=key,
                chunk_index=int(episode[f"videos/{key}/chunk_index"]),
                file_index=int(episode[f"videos/{key}/file_index"]),
            )
            if relative not in cache:
                path = root / relative
                if not path.is_file() or path.stat().st_size == 0:
                    problems.append(f"{key} episode {position}: {relative} missing or empty")
                    cache[relative] = []
                    continue
                stream = probe(path)
                for name, actual in (
                    ("video.codec", stream.codec),
                    ("video.pix_fmt", stream.pix_fmt),
                ):
                    if name in declared and declared[name] != actual:
                        formats.append(
                            f"{relative}: {name} is {actual}, info says {declared[name]}"
                        )
                cache[relative] = decoded_pts(path)[0] if deep is None else packet_pts(path)
            times = np.array(cache[relative])
            begin = float(episode[f"videos/{key}/from_timestamp"])
            end = float(episode[f"videos/{key}/to_timestamp"])
            if deep is not None and position in deep and len(times):
                times = np.array(decoded_pts_between(root / relative, begin, end, TOLERANCE_S))
            inside = times[(times >= begin - TOLERANCE_S) & (times < end - TOLERANCE_S)]
            if deep is None or position in deep:
                decoded += len(inside)
            else:
                counted += len(inside)
            length = int(episode["length"])
            if len(inside) != length:
                problems.append(
                    f"{key} episode {position}: {len(inside)} frames in "
                    f"[{begin:.4f}, {end:.4f}), length {length}"
                )
                continue
            steps = np.diff(inside)
            if len(steps) and float(np.max(np.abs(steps - 1.0 / fps))) > TOLERANCE_S:
                problems.append(f"{key} episode {position}: frames not 1/{fps} s apart")
            if length and abs(inside[0] - begin) > TOLERANCE_S:
                problems.append(
                    f"{key} episode {position}: first frame at {inside[0]:.4f}, "
                    f"from_timestamp {begin:.4f}"
                )
    by_packet = f", {counted} counted by packet (episodes verified before)" if counted else ""
    report.add(
        "video_frames", problems, f"{decoded} frames decoded{by_packet} in {len(video_keys)} keys"
    )
    report.add("video_format", formats, "codec and pixel format as declared")


def _stat_shape(feature: dict[str, Any]) -> tuple[int, ...]:
    shape = tuple(int(s) for s in feature.get("shape", [1]))
    if feature.get("dtype") in ("video", "image"):
        channels = shape[-1] if len(shape) == 3 else 1
        return (channels, 1, 1)
    return shape


def _check_stats(report: Report, root: Path, info: dict[str, Any]) -> None:
    path = root / lay.STATS_PATH
    if not path.is_file():
        report.add("stats", [f"no {lay.STATS_PATH}"], "")
        return
    data = json.loads(path.read_text())
    problems = []
    for key, feature in info["features"].items():
        if feature.get("dtype") in ("string", "language"):
            continue
        if key not in data:
            problems.append(f"no stats for {key}")
            continue
        for stat in STAT_KEYS:
            if stat not in data[key]:
                problems.append(f"{key}: no {stat}")
                continue
            shape = np.asarray(data[key][stat]).shape
            wanted = (1,) if stat == "count" else _stat_shape(feature)
            if shape != wanted:
                problems.append(f"{key}/{stat} has shape {shape}, expected {wanted}")
    report.add("stats", problems, f"{len(data)} features with {len(STAT_KEYS)} stats each")


def _check_manifest(report: Report, root: Path) -> None:
    """Our releases: every file manifest.json lists has its size and SHA-256, none is extra."""
    path = root / "manifest.json"
    if not path.is_file():
        return
    listed = {f["path"]: f for f in json.loads(path.read_text()).get("files", [])}
    problems = []
    for relative, entry in listed.items():
        file = root / relative
        if not file.is_file():
            problems.append(f"{relative} is missing")
        elif file.stat().st_size != int(entry["bytes"]) or sha256_file(file) != entry["sha256"]:
            problems.append(f"{relative} differs from manifest.json")
    present = {p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()}
    problems += [f"{extra} is not in manifest.json" for extra in sorted(
        present - set(listed) - {"manifest.json"})]  # fmt: skip
    report.add("manifest", problems, f"{len(listed)} files as manifest.json lists them")


def verify_dataset(
    root: Path,
    *,
    decode: bool = True,
    deep: Collection[int] | None = None,
    report: Report | None = None,
) -> Report:
    """Run every structural check on the dataset at `root` (a DatasetError if it is not a
    LeRobot dataset at all). `deep`: check only these positions' frames by decoding
    (incremental, see the module doc); None decodes everything. `report`: add to it."""
    report = report if report is not None else Report(root)
    info = _read_info(root)
    episodes = _episodes_table(root).sort_by("episode_index").to_pylist()
    report.episodes, report.frames = len(episodes), int(info.get("total_frames") or 0)
    _check_manifest(report, root)
    _check_info(report, info, episodes)
    _check_ranges(report, episodes)
    try:
        tasks = lay.read_tasks(root / lay.TASKS_PATH)
    except (OSError, ValueError) as exc:
        tasks = {}
        report.add("tasks", [f"{lay.TASKS_PATH}: {exc}"], "")
    else:
        count = info.get("total_tasks")
        report.add(
            "tasks",
            [] if count == len(tasks) else [f"total_tasks {count}, tasks.parquet has {len(tasks)}"],
            f"{len(tasks)} task(s)",
        )
    if "features" in info and isinstance(info.get("fps"), int):
        _check_rows(report, root, info, episodes, set(tasks))
        if decode:
            _check_videos(report, root, info, episodes, deep)
        _check_stats(report, root, info)
    return report


def summary_lines(report: Report) -> Iterable[str]:
    for check in report.checks:
        yield f"{'ok  ' if check.passed else 'FAIL'} {check.name}: {check.detail}"
