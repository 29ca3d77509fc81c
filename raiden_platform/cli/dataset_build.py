"""What `raiden dataset build` and `raiden dataset verify` do: the up-to-date check before
anything starts (so an unchanged rebuild returns at once), the flow run in this process or a
local build without Prefect, and verification of a directory or a stored release."""

from __future__ import annotations

import json
import shutil
import tempfile
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sqlalchemy.exc import SQLAlchemyError

from raiden_platform.cli.output import info, stdout
from raiden_platform.cli.state import CliState
from raiden_platform.datasets import writer_version
from raiden_platform.datasets.options import ExportOptions, parse_options
from raiden_platform.db import release_trust, releases
from raiden_platform.db.datasets import get_dataset
from raiden_platform.db.engine import session_scope
from raiden_platform.db.models import Episode
from raiden_platform.errors import DatasetError, RaidenError, UserError

if TYPE_CHECKING:
    from raiden_platform.datasets.verify import Check


def _options(cli: CliState, name: str, fmt: str | None) -> ExportOptions:
    with session_scope(cli.sessions()) as session:
        values = dict(get_dataset(session, name).export_options)
    return parse_options({**values, "format": fmt} if fmt else values)


def build(cli: CliState, name: str, fmt: str | None, local: Path | None) -> None:
    started = time.perf_counter()
    options = _options(cli, name, fmt)
    with session_scope(cli.sessions()) as session:
        current = releases.published_for(
            session, name, options.format, options.parameters(), writer_version(options.format)
        )
    if current is not None:
        info(
            f"{name}@{current.version} is up to date ({current.episode_count} episodes, "
            f"{current.uri}); nothing to do ({time.perf_counter() - started:.2f} s)"
        )
        return
    if local is not None:
        _build_local(cli, name, options, local)
        return
    from raiden_platform.cli.processing_view import (
        describe_api,
        prepare_prefect_environment,
        progress_bars,
    )

    prepare_prefect_environment(cli.config_file, quiet_console=True)
    info(f"building {name} with {describe_api()}")
    from flows.build_dataset import build_dataset
    from flows.states import state_result

    with progress_bars():
        state = build_dataset(name, fmt=fmt, return_state=True)
    if not state.is_completed():
        try:
            state_result(state)
        except RaidenError:
            raise
        except Exception as exc:
            raise DatasetError(f"{name}: the build failed: {exc}") from None
    result = state_result(state)
    info(
        f"{result['release']} {result['outcome']} at {result['uri']} "
        f"({result.get('encoded', 0)} of {result.get('episodes', 0)} episodes encoded, "
        f"{time.perf_counter() - started:.1f} s)"
    )


@contextmanager
def _failing_unpublished(cli: CliState, plan: releases.ReleasePlan, target: Path) -> Iterator[None]:
    """On any error: no release directory left, the release marked failed with the reason."""
    try:
        yield
    except BaseException as exc:
        shutil.rmtree(target, ignore_errors=True)
        with session_scope(cli.sessions()) as session:
            releases.fail_release(session, plan.release_id, str(exc) or repr(exc))
        raise


def _publish_local(cli: CliState, plan: releases.ReleasePlan, target: Path,
                   rows: list[releases.EpisodeRows], size_bytes: int, max_error: int | None,
                   filled: int | None, frames: int | None = None) -> None:  # fmt: skip
    from raiden_platform.datasets.parts import manifest_sha256

    with session_scope(cli.sessions()) as session:
        releases.publish_release(session, plan.release_id, uri=target.as_uri(),
                                 manifest_sha256=manifest_sha256(target), rows=rows,
                                 size_bytes=size_bytes, max_time_error_ns=max_error,
                                 filled_rows=filled, frame_count=frames)  # fmt: skip


def _build_local(cli: CliState, name: str, options: ExportOptions, root: Path) -> None:
    """The same steps as the flow, here: parts in DATA/datasets/parts, the release in
    ROOT/NAME/vN, published in SQL with its file:// URI once verified."""
    from rich.progress import Progress

    from raiden_platform.cli.output import stderr
    from raiden_platform.datasets.lerobot_episode import export_episode
    from raiden_platform.datasets.lerobot_release import ReleaseInfo, write_release
    from raiden_platform.datasets.parts import EpisodePart, load_part, manifest_sha256
    from raiden_platform.datasets.processed import load_processed
    from raiden_platform.datasets.release_verify import verify_built_release

    data_dir = cli.settings.data_dir
    with session_scope(cli.sessions()) as session:
        plan = releases.plan_release(
            session, name, options.format, options.parameters(), writer_version(options.format)
        )
    target = root.absolute() / name / f"v{plan.version}"
    if options.format == "webdataset":
        _build_shards_local(cli, plan, options, target)
        return
    sources = {str(e.episode_id): data_dir / e.processed_path for e in plan.episodes}
    with _failing_unpublished(cli, plan, target):
        with Progress(console=stderr, transient=True) as bars:
            overall = bars.add_task(f"{name}@{plan.version}", total=len(plan.episodes))

            def one(index: int) -> EpisodePart:
                episode, key = plan.episodes[index], plan.export_keys[index]
                part_dir = data_dir / "datasets" / "parts" / key
                part = load_part(part_dir)
                if part is None or part.export_key != key:  # another export's: redo it
                    task = bars.add_task(episode.label, total=None)
                    part = export_episode(
                        load_processed(data_dir / episode.processed_path),
                        part_dir,
                        options,
                        key,
                        keep_ranges=episode.keep_ranges,
                        progress=lambda d, t: bars.update(task, completed=d, total=t),
                        verify=True,
                    )
                bars.advance(overall)
                return part

            with ThreadPoolExecutor(2) as pool:
                parts = list(pool.map(one, range(len(plan.episodes))))
        release_info = ReleaseInfo(
            name,
            plan.version,
            plan.content_key,
            options.robot_type,
            options.chunks_size,
            options.data_files_size_in_mb,
            options.video_files_size_in_mb,
            list(sources),
        )
        part_manifests = [manifest_sha256(p.path) for p in parts]
        written = write_release(parts, target, release_info)
        with session_scope(cli.sessions()) as session:
            untrusted = release_trust.positions_to_check(session, plan.export_keys, part_manifests)
        report = verify_built_release(target, parts, plan.export_keys, untrusted, sources.get)
        if not report.passed:
            raise DatasetError(
                f"{name}@{plan.version} failed verification: {report.first_failure()}"
            )
        for note in report.notes:
            info(f"{name}@{plan.version}: {note}")
        rows = [
            releases.EpisodeRows(i, a, b, int(p.meta["source_frames"]), digest)
            for i, ((a, b), p, digest) in enumerate(
                zip(written.rows, parts, part_manifests, strict=True)
            )
        ]
        _publish_local(cli, plan, target, rows, written.size_bytes,
                       written.max_time_error_ns, written.filled_rows)  # fmt: skip
    info(
        f"{name}@{plan.version} published at {target} ({written.episodes} episodes, "
        f"{written.frames} frames, {written.size_bytes / 1e6:.1f} MB)"
    )


def _build_shards_local(
    cli: CliState, plan: releases.ReleasePlan, options: ExportOptions, target: Path
) -> None:
    from raiden_platform.datasets.processed import load_processed
    from raiden_platform.datasets.webdataset import verify_shards, write_shards

    ref = f"{plan.dataset}@{plan.version}"
    with _failing_unpublished(cli, plan, target):
        episodes = [load_processed(cli.settings.data_dir / e.processed_path) for e in plan.episodes]
        written = write_shards(
            episodes,
            target,
            options,
            {"dataset": plan.dataset, "version": plan.version, "content_key": plan.content_key},
            [e.keep_ranges for e in plan.episodes],
        )
        problems = verify_shards(target)
        if problems:
            raise DatasetError(f"{ref} failed verification: {problems[0]}")
        _publish_local(cli, plan, target, [], written.size_bytes, None, None, written.samples)
    info(f"{ref} published at {target} ({written.samples} samples in {written.shards} shards)")


def _local_copy(cli: CliState, where: str, scratch: Path) -> Path:
    if where.startswith("file://"):
        from urllib.parse import unquote, urlparse

        return Path(unquote(urlparse(where).path))
    if not where.startswith("s3://"):
        return Path(where)
    from flows import dataset_store
    from raiden_platform.storage.s3 import S3ObjectStore, make_s3_client

    bucket, _, prefix = where.removeprefix("s3://").partition("/")
    store = S3ObjectStore(make_s3_client(cli.settings.s3_endpoint_url), bucket)
    return dataset_store.fetch(store, prefix.rstrip("/"), scratch / "release")


def _deep(cli: CliState, root: Path) -> set[int] | None:
    """An incremental verify of our release: the positions whose exports no other published
    release holds (None, every episode, when this is not our release or there is no
    database)."""
    raiden = root / "meta" / "raiden.json"
    if not raiden.is_file():
        return None
    meta = json.loads(raiden.read_text())
    keys = [str(e.get("export_key", "")) for e in meta.get("episodes", [])]
    try:
        with session_scope(cli.sessions()) as session:
            return set(release_trust.positions_to_check(
                session, keys, except_content_key=str(meta.get("content_key")))
            )  # fmt: skip
    except (UserError, SQLAlchemyError):
        return None


def _processed_dirs(cli: CliState, root: Path) -> dict[str, Path] | None:
    raiden = root / "meta" / "raiden.json"
    if not raiden.is_file():
        return None
    ids = [str(e["episode_id"]) for e in json.loads(raiden.read_text())["episodes"]]
    try:
        with session_scope(cli.sessions()) as session:
            rows = {
                str(e.id): e.processed_path
                for e in session.query(Episode).filter(Episode.id.in_(ids))
            }
    except UserError:
        return None
    found = {i: cli.settings.data_dir / p for i, p in rows.items() if p}
    if set(found) != set(ids) or not all((p / "manifest.json").is_file() for p in found.values()):
        return None  # not every episode's processed files are here
    return found


def _checks_table(checks: list[Check]) -> Any:
    """The verifier's checks: names whole, the details wrapped to the terminal."""
    from rich.table import Table

    out = Table(header_style="bold")
    out.add_column("check", no_wrap=True)
    out.add_column("result", no_wrap=True)
    out.add_column("detail", overflow="fold")
    for check in checks:
        out.add_row(check.name, "ok" if check.passed else "FAILED", check.detail)
    return out


def verify(cli: CliState, where: str, min_psnr: float, *, full: bool = False) -> bool:
    """Verify a release directory or URI: of our releases, only the episodes no other
    published release holds are decoded and compared (`full`: every one)."""
    from raiden_platform.datasets.verify import verify_dataset
    from raiden_platform.datasets.verify_media import check_against_processed

    with tempfile.TemporaryDirectory(prefix="raiden-verify-") as scratch:
        root = _local_copy(cli, where, Path(scratch))
        if not root.is_dir():
            raise UserError(f"{where}: no such directory")
        deep = None if full else _deep(cli, root)
        report = verify_dataset(root, deep=deep)
        processed = _processed_dirs(cli, root)
        if processed:
            check_against_processed(report, root, processed.get, min_psnr_db=min_psnr,
                                    deep=deep)  # fmt: skip
    stdout.print(_checks_table(report.checks))
    if processed is None:
        info(
            "not one of our releases (or no database here): decoded frames were not "
            "compared with processed episodes"
        )
    verdict = "passes" if report.passed else f"fails {len(report.failed())} check(s)"
    info(f"{where}: {report.episodes} episodes, {report.frames} frames; {verdict}")
    return report.passed
