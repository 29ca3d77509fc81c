"""Dataset export: processed episodes into LeRobot v3.0 datasets and WebDataset shards, and a
verifier for LeRobot v3.0 directories. A pure core: files in, files out; no database, no
Prefect, no object store, no lerobot or torch (pyarrow and PyAV do the formats).

    episode = load_processed(path)                 # checks its manifest first
    part = export_episode(episode, part_dir, options)   # encodes one episode (cacheable)
    release = write_release(parts, release_dir, meta)  # LeRobot layout, no re-encoding
    report = verify_dataset(release_dir)           # any LeRobot v3.0 directory

The flows (`flows/build_dataset.py`) and `raiden dataset` orchestrate these; the database
records which episodes and conversions a release holds (`raiden_platform.db.releases`).
"""

WRITER_VERSION = "1"  # LeRobot: bump when the export of the same inputs would change
#: WebDataset shards (2: upstream's per-side joint keys and the end-effector poses).
SHARD_WRITER_VERSION = "2"


def writer_version(fmt: str) -> str:
    """The writer version a release of format `fmt` records (its content key hashes it)."""
    return SHARD_WRITER_VERSION if fmt == "webdataset" else WRITER_VERSION
