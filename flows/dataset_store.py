"""Where dataset builds keep things in the object store, and moving trees in and out of it.

    <prefix>/datasets/_parts/<export key>/...      one episode's export (manifest last)
    <prefix>/datasets/<name>/v<version>/...        a release (manifest.json last)

Parts go through the store so that whichever worker exported an episode, the aggregating one
finds it, and a build that crashed resumes from what is stored. A tree's manifest is its
completion marker: a reader that finds it can trust every other object is there.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from raiden_platform.datasets.parts import MANIFEST_FILE, commit_dir, staging_dir
from raiden_platform.storage import ObjectStore, TreeFile, upload_tree
from raiden_platform.storage.base import PutResult

PARTS = "_parts"


def datasets_prefix(prefix: str) -> str:
    return "/".join(p for p in (prefix.strip("/"), "datasets") if p)


def part_prefix(prefix: str, export_key: str) -> str:
    return f"{datasets_prefix(prefix)}/{PARTS}/{export_key}"


def release_prefix(prefix: str, name: str, version: int) -> str:
    return f"{datasets_prefix(prefix)}/{name}/v{version}"


def _manifest_files(root: Path) -> list[TreeFile]:
    manifest = json.loads((root / MANIFEST_FILE).read_text())
    return [TreeFile(f["path"], f["sha256"], int(f["bytes"])) for f in manifest["files"]]


def upload(store: ObjectStore, root: Path, key_prefix: str) -> list[PutResult]:
    """Upload the tree at `root` (its manifest lists the files), the manifest last; objects
    already stored with the same checksum are skipped."""
    return upload_tree(store, root, key_prefix, _manifest_files(root), MANIFEST_FILE)


def stored_completely(store: ObjectStore, root: Path, key_prefix: str) -> list[str]:
    """What is wrong with the stored copy of the tree at `root`: objects missing or of
    another size or checksum (empty when every object is there as the manifest says)."""
    listed = {info.key: info for info in store.list(key_prefix.rstrip("/") + "/")}
    problems = []
    for entry in [*_manifest_files(root), TreeFile(MANIFEST_FILE, "", 0)]:
        key = f"{key_prefix}/{entry.relative_path}"
        info = listed.get(key)
        if info is None:
            problems.append(f"{key} is missing")
        elif entry.sha256 and (
            info.size_bytes != entry.size_bytes or (info.sha256 and info.sha256 != entry.sha256)
        ):
            problems.append(f"{key} differs from the local file")
    return problems


def is_stored(store: ObjectStore, key_prefix: str) -> bool:
    return store.exists(f"{key_prefix}/{MANIFEST_FILE}")


def fetch(store: ObjectStore, key_prefix: str, target: Path) -> Path:
    """Download the tree under `key_prefix` (manifest first, then what it lists) to `target`,
    via a staging dir so `target` is whole or absent."""
    staging = staging_dir(target)  # its own: two fetches of one tree keep apart
    staging.mkdir(parents=True)
    try:
        store.get_file(f"{key_prefix}/{MANIFEST_FILE}", staging / MANIFEST_FILE)
        for entry in _manifest_files(staging):
            store.get_file(f"{key_prefix}/{entry.relative_path}", staging / entry.relative_path)
        commit_dir(staging, target)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return target
