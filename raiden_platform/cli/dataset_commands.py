"""`raiden dataset`: named selections of episodes, built into versioned releases (LeRobot
v3.0 or WebDataset), listed, shown, compared and verified. See docs/datasets.md."""

from __future__ import annotations

import uuid
from dataclasses import asdict
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated

import typer

from raiden_platform.cli.output import info, print_json, stdout, table, when
from raiden_platform.cli.state import CliState
from raiden_platform.db import datasets, episodes, releases
from raiden_platform.db.engine import session_scope
from raiden_platform.db.states import Verdict
from raiden_platform.errors import UserError

app = typer.Typer(
    help="Dataset releases: create, build, list, show, verify, diff.", no_args_is_help=True
)


def _when(value: str | None, option: str) -> datetime | None:
    if value is None:
        return None
    try:
        parsed = datetime.fromisoformat(value)
    except ValueError:
        raise UserError(
            f"{option} {value!r}: use an ISO date or time (2026-12-01, 2026-12-01T14:00+00:00)"
        ) from None
    if parsed.tzinfo is None:
        parsed = parsed.replace(tzinfo=UTC)
    return parsed


def _depth_ranges(values: list[str]) -> dict[str, float]:
    ranges = {}
    for value in values:
        camera, _, metres = value.partition("=")
        try:
            ranges[camera] = float(metres)
        except ValueError:
            raise UserError(f"--depth-max {value!r}: use CAMERA=METRES (scene=4.095)") from None
    return ranges


def _size(value: str | None) -> tuple[int, int] | None:
    """--resize HxW (None: as stored); an empty or malformed value is an error, never off."""
    if value is None:
        return None
    height, _, width = value.strip().lower().partition("x")
    try:
        size = int(height), int(width)
    except ValueError:
        raise UserError(f"--resize {value!r}: use HxW, two whole numbers (e.g. 224x224)") from None
    if min(size) < 1:
        raise UserError(f"--resize {value}: height and width must be at least 1 (e.g. 224x224)")
    return size


def _shard_numbers(stats_stride: int, still_threshold: float | None) -> None:
    """The shard flags pydantic would otherwise reject in its own words."""
    if stats_stride < 1:
        raise UserError(
            f"--stats-stride {stats_stride}: must be at least 1 (1: every sample feeds the stats)"
        )
    if still_threshold is not None and not still_threshold > 0.0:
        raise UserError(
            f"--still-threshold {still_threshold:g}: must be more than 0 metres (e.g. 0.05; "
            "leave it out to keep still samples)"
        )


@app.command("create")
def create_command(
    ctx: typer.Context,
    name: Annotated[str, typer.Argument(help="Dataset name: letters, digits, _ or -.")],
    task: Annotated[list[str], typer.Option("--task", "-t", help="Task(s) to include.")],
    verdict: Annotated[str, typer.Option(help="success, failure, pending or any.")] = "success",
    teacher: Annotated[list[str] | None, typer.Option(help="Only these teachers.")] = None,
    rig: Annotated[list[str] | None, typer.Option(help="Only these rigs.")] = None,
    since: Annotated[str | None, typer.Option(help="Started at or after (ISO).")] = None,
    until: Annotated[str | None, typer.Option(help="Started before (ISO).")] = None,
    include: Annotated[list[str] | None, typer.Option(help="Add these episodes.")] = None,
    exclude: Annotated[list[str] | None, typer.Option(help="Leave these episodes out.")] = None,
    description: Annotated[str, typer.Option("--description", "-d")] = "",
    fmt: Annotated[str, typer.Option("--format", help="lerobot or webdataset.")] = "lerobot",
    vcodec: Annotated[str, typer.Option(help="RGB codec: libsvtav1 (AV1) or h264.")] = "libsvtav1",
    crf: Annotated[int, typer.Option(help="RGB quality (lower: better, larger).")] = 30,
    depth: Annotated[bool, typer.Option(help="Export depth videos.")] = True,
    depth_max: Annotated[
        list[str] | None,
        typer.Option(
            help="CAMERA=METRES: top of a camera's depth range (default 4.095: 1 mm per code)."
        ),
    ] = None,
    resize: Annotated[
        str | None, typer.Option(help="WebDataset: resize the JPEGs to HxW (384x384).")
    ] = None,
    depth_png: Annotated[
        bool, typer.Option(help="WebDataset: add each image's 16-bit depth PNG.")
    ] = False,
    stats_stride: Annotated[
        int, typer.Option(help="WebDataset: every N-th sample feeds stats.json.")
    ] = 1,
    still_threshold: Annotated[
        float | None,
        typer.Option(help="WebDataset: drop samples whose arms move less (m; upstream 0.05)."),
    ] = None,
) -> None:
    """Create a dataset: which episodes it holds (only uploaded ones are ever selected) and
    how it is exported. Build it with `raiden dataset build NAME`."""
    from raiden_platform.datasets.options import parse_options

    cli: CliState = ctx.obj
    _shard_numbers(stats_stride, still_threshold)
    options = parse_options(
        {
            "format": fmt,
            "vcodec": vcodec,
            "crf": crf,
            "depth": depth,
            "depth_max_m": _depth_ranges(depth_max or []),
            "resize": _size(resize),
            "depth_png": depth_png,
            "stats_stride": stats_stride,
            "still_threshold_m": still_threshold,
        }
    )
    with session_scope(cli.sessions()) as session:

        def resolve(refs: list[str] | None) -> tuple[uuid.UUID, ...]:
            return tuple(episodes.resolve_episode(session, r).id for r in refs or [])

        selection = datasets.Selection(
            tasks=tuple(task),
            verdict=None if verdict == "any" else Verdict(verdict),
            teachers=tuple(teacher or ()),
            rigs=tuple(rig or ()),
            since=_when(since, "--since"),
            until=_when(until, "--until"),
            include=resolve(include),
            exclude=resolve(exclude),
        )
        datasets.create_dataset(
            session,
            name,
            selection,
            description=description,
            export_options=options.model_dump(mode="json"),
        )
        matched = datasets.select_episodes(session, selection)
    info(f"dataset {name}: {selection.describe()}; {len(matched)} uploaded episode(s) match now")


@app.command("build")
def build_command(
    ctx: typer.Context,
    name: Annotated[str, typer.Argument(help="The dataset.")],
    fmt: Annotated[
        str | None, typer.Option("--format", help="lerobot or webdataset (default: the dataset's).")
    ] = None,
    local: Annotated[
        Path | None,
        typer.Option(
            "--local", help="Build here, into DIR/NAME/vN, without Prefect or the object store."
        ),
    ] = None,
) -> None:
    """Build the dataset's next release: a no-op when a published release has the same
    episodes, conversions and parameters; otherwise a new version that encodes only episodes
    no earlier build exported. Without --local, runs the `build-dataset` flow here and
    uploads to <prefix>/datasets/NAME/vN/ (published only once every object is verified)."""
    from raiden_platform.cli import dataset_build

    dataset_build.build(ctx.obj, name, fmt, local)


@app.command("list")
def list_command(
    ctx: typer.Context, as_json: Annotated[bool, typer.Option("--json")] = False
) -> None:
    """Every dataset with its newest release."""
    cli: CliState = ctx.obj
    with session_scope(cli.sessions()) as session:
        rows = datasets.list_datasets(session)
    if as_json:
        print_json([asdict(r) for r in rows])
        return
    body = [
        [
            r.name,
            r.selection,
            r.releases,
            r.latest_version,
            r.latest_state,
            r.latest_episodes,
            r.latest_frames,
        ]
        for r in rows
    ]
    stdout.print(
        table(
            None,
            ["dataset", "selection", "releases", "latest", "state", "episodes", "frames"],
            body,
        )
    )


@app.command("show")
def show_command(
    ctx: typer.Context,
    ref: Annotated[str, typer.Argument(metavar="NAME[@VERSION]")],
    as_json: Annotated[bool, typer.Option("--json")] = False,
) -> None:
    """A dataset's releases, or one release and its episodes."""
    cli: CliState = ctx.obj
    name, version = releases.parse_ref(ref)
    with session_scope(cli.sessions()) as session:
        dataset = datasets.get_dataset(session, name)
        selection = datasets.Selection.from_json(dataset.selection).describe()
        if version is None:
            found = releases.releases_of(session, name)
            rows = [
                [
                    f"v{r.version}",
                    r.state,
                    r.format,
                    r.episode_count,
                    r.frame_count,
                    r.content_key[:12],
                    when(r.published_at),
                    r.uri or r.error or "-",
                ]
                for r in found
            ]
            if as_json:
                print_json(
                    [
                        {
                            "version": r.version,
                            "state": r.state,
                            "uri": r.uri,
                            "content_key": r.content_key,
                        }
                        for r in found
                    ]
                )
                return
            info(f"{name}: {selection}")
            stdout.print(
                table(
                    None,
                    [
                        "release",
                        "state",
                        "format",
                        "episodes",
                        "frames",
                        "content key",
                        "published",
                        "where",
                    ],
                    rows,
                )
            )
            return
        release = releases.get_release(session, name, version)
        members = releases.release_episodes(session, release.id)
    if as_json:
        print_json(
            {
                "version": release.version,
                "state": release.state,
                "uri": release.uri,
                "episodes": [
                    {
                        "episode": str(m.episode_id),
                        "label": m.label,
                        "conversion_key": m.conversion_key,
                        "rows": [m.row_from, m.row_to],
                    }
                    for m in members
                ],
            }
        )
        return
    error = f" ({release.error})" if release.error else ""
    info(
        f"{name}@{release.version}: {release.state}{error}, {release.format}, "
        f"{release.episode_count} episodes, {release.frame_count} frames, largest "
        f"|real - k/fps| {(release.max_time_error_ns or 0) / 1e6:.3f} ms, "
        f"{release.filled_rows or 0} filled rows; {release.uri or 'not stored'}"
    )
    stdout.print(
        table(
            None,
            ["#", "episode", "uuid", "conversion key", "rows"],
            [
                [
                    m.position,
                    m.label,
                    str(m.episode_id)[:8],
                    m.conversion_key[:12],
                    f"{m.row_from}-{m.row_to}" if m.row_from is not None else "-",
                ]
                for m in members
            ],
        )
    )


@app.command("diff")
def diff_command(
    ctx: typer.Context,
    a: Annotated[str, typer.Argument(metavar="NAME@A")],
    b: Annotated[str, typer.Argument(metavar="NAME@B")],
) -> None:
    """What changed from release A to release B: episodes added, removed, reconverted."""
    cli: CliState = ctx.obj
    (name_a, version_a), (name_b, version_b) = releases.parse_ref(a), releases.parse_ref(b)
    if name_a != name_b or version_a is None or version_b is None:
        raise UserError("give two releases of one dataset: NAME@A NAME@B (picks@3 picks@4)")
    with session_scope(cli.sessions()) as session:
        changes = releases.diff_releases(session, name_a, version_a, version_b)
    if not changes:
        info(f"{name_a}@{version_a} and @{version_b} hold the same episodes and conversions")
        return
    stdout.print(
        table(
            None,
            ["change", "episode", "uuid"],
            [[c.change, c.label, str(c.episode_id)] for c in changes],
        )
    )


@app.command("verify")
def verify_command(
    ctx: typer.Context,
    where: Annotated[
        str,
        typer.Argument(
            metavar="PATH|URI",
            help="A LeRobot v3.0 directory, or a release's s3:// or file:// URI.",
        ),
    ],
    min_psnr: Annotated[float, typer.Option(help="RGB PSNR floor (dB), our releases.")] = 28.0,
    full: Annotated[
        bool,
        typer.Option(
            "--full", help="Decode every episode, also those another published release holds."
        ),
    ] = False,
) -> None:
    """Check a LeRobot v3.0 dataset without lerobot or torch (see docs/datasets.md for the
    list); for our own releases, also decoded depth and RGB against the processed episodes,
    of the episodes no other published release holds unless --full. Exit 1 if any check
    fails."""
    from raiden_platform.cli import dataset_build

    if not dataset_build.verify(ctx.obj, where, min_psnr, full=full):
        raise typer.Exit(1)


def register(app_: typer.Typer) -> None:
    app_.add_typer(app, name="dataset")
