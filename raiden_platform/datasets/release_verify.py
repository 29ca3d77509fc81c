"""The verification of a release our build has just written from its parts, shared by the
`build-dataset` flow and `raiden dataset build --local` (no Prefect, no database here: the
caller says which positions no published release holds).

The frames of each episode were checked against its PNGs by its own export, or passed in a
published release: those are counted by packet, and only an episode with neither (a part
without a passing verdict of its own, or one of another export) is decoded and compared.
Every structural check runs on every episode."""

from __future__ import annotations

from collections.abc import Callable, Collection
from pathlib import Path

from raiden_platform.datasets.parts import EpisodePart
from raiden_platform.datasets.verify import Report, verify_dataset
from raiden_platform.datasets.verify_media import (
    DEFAULT_MIN_PSNR_DB,
    check_against_processed,
    export_media_note,
    still_to_compare,
)


def verify_built_release(
    target: Path,
    parts: list[EpisodePart],
    export_keys: list[str],
    untrusted: Collection[int],
    processed_dir: Callable[[str], Path | None],
    *,
    min_psnr_db: float = DEFAULT_MIN_PSNR_DB,
) -> Report:
    """The report on the release at `target`, written from `parts` (the release's
    `export_keys`, in order); `untrusted`: the positions no published release holds;
    `processed_dir`: an episode id's processed episode. Its notes say what the parts'
    verdicts spared."""
    metas = [p.meta for p in parts]
    deep = still_to_compare(metas, export_keys, untrusted, min_psnr_db=min_psnr_db)
    report = verify_dataset(target, deep=deep)
    check_against_processed(report, target, processed_dir, min_psnr_db=min_psnr_db, deep=deep)
    report.notes.append(export_media_note(metas, untrusted, deep, min_psnr_db=min_psnr_db))
    return report
