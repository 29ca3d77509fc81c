"""The upload stage: the raw and the processed episode to the object store, each tree with its
manifest last (the processed manifest is the very last object), objects already stored with
the same checksum skipped, so a retried upload only sends what is missing."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from prefect import task

from flows.progress import progress
from raiden_platform.db.files import FileRecord
from raiden_platform.episode import Manifest
from raiden_platform.storage import MANIFEST_NAME, ObjectStore, PutResult, TreeFile, upload_tree


@dataclass(frozen=True, slots=True)
class TreeToUpload:
    root_dir: Path
    key_prefix: str
    files: list[FileRecord]  # the manifest's entries (the manifest itself is added last)
    manifest_dir: Path | None = None  # where manifest.json is, when not in root_dir (imports)


@dataclass(frozen=True, slots=True)
class UploadSummary:
    keys: dict[str, dict[str, str]]  # area ("raw", "processed") -> relative path -> key
    manifest_keys: dict[str, str]  # area -> the manifest's key
    sent: int
    skipped: int
    bytes_sent: int
    seconds: float


def manifest_files(directory: Path) -> list[FileRecord]:
    """The files a committed episode directory lists in its manifest."""
    manifest = Manifest.model_validate_json((directory / MANIFEST_NAME).read_text())
    return [FileRecord(e.path, e.bytes, e.sha256) for e in manifest.files]


@task(name="upload", task_run_name="upload-{label}", persist_result=False)
def upload_episode(
    store: ObjectStore, trees: dict[str, TreeToUpload], *, label: str
) -> UploadSummary:
    """Upload each tree in order; StorageError (retried by the task's options) on failure."""
    started = time.perf_counter()
    sink = progress()
    total = sum(f.size_bytes for tree in trees.values() for f in tree.files)
    done_before = 0
    keys: dict[str, dict[str, str]] = {}
    manifests: dict[str, str] = {}
    results: list[PutResult] = []
    for area, tree in trees.items():
        offset = done_before

        def report(done: int, _total: int, offset: int = offset) -> None:
            sink.bytes_sent(label, min(offset + done, total), total)

        files = [TreeFile(f.relative_path, f.sha256, f.size_bytes) for f in tree.files]
        put = upload_tree(
            store,
            tree.root_dir,
            tree.key_prefix,
            files,
            progress=report,
            manifest_dir=tree.manifest_dir,
        )
        results += put
        done_before += sum(f.size_bytes for f in tree.files)
        listed = {f.relative_path for f in tree.files}
        prefix = tree.key_prefix.strip("/") + "/"
        keys[area] = {}
        for result in put:
            relative = result.key.removeprefix(prefix)
            if relative in listed:
                keys[area][relative] = result.key
            else:
                manifests[area] = result.key
    return UploadSummary(
        keys=keys,
        manifest_keys=manifests,
        sent=sum(not r.skipped for r in results),
        skipped=sum(r.skipped for r in results),
        bytes_sent=sum(r.size_bytes for r in results if not r.skipped),
        seconds=time.perf_counter() - started,
    )
