"""Object storage: one interface (`ObjectStore`), two implementations.

`LocalObjectStore` (a directory; the default when no bucket is configured, and the test double)
is exported here. `S3ObjectStore` and `make_s3_client` live in `raiden_platform.storage.s3`,
imported only where a bucket is configured, so importing this package does not load boto3.
"""

from raiden_platform.storage.base import (
    MANIFEST_NAME,
    ByteProgress,
    EpisodeArea,
    ObjectInfo,
    ObjectStore,
    PutResult,
    TreeFile,
    TreeProgress,
    check_key,
    download_tree,
    episode_key,
    sha256_file,
    upload_tree,
)
from raiden_platform.storage.local import LocalObjectStore

__all__ = [
    "MANIFEST_NAME",
    "ByteProgress",
    "EpisodeArea",
    "LocalObjectStore",
    "ObjectInfo",
    "ObjectStore",
    "PutResult",
    "TreeFile",
    "TreeProgress",
    "check_key",
    "download_tree",
    "episode_key",
    "sha256_file",
    "upload_tree",
]
