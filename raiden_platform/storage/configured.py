"""The object store a deployment is configured for: S3 when a bucket is set, otherwise the
local directory store (the embedded default)."""

from __future__ import annotations

from pathlib import Path

from raiden_platform.settings import Settings
from raiden_platform.storage.base import ObjectStore
from raiden_platform.storage.local import LocalObjectStore

LOCAL_STORE_DIR = "object-store"


def configured_store(bucket: str | None, endpoint_url: str | None, data_dir: Path) -> ObjectStore:
    if bucket is None:
        return LocalObjectStore(data_dir / LOCAL_STORE_DIR)
    from raiden_platform.storage.s3 import S3ObjectStore, make_s3_client

    return S3ObjectStore(make_s3_client(endpoint_url), bucket)


def store_for(settings: Settings) -> ObjectStore:
    """The store `settings` name, with their boto3 attempts per request (the flows, the
    recorder's after-commit upload, the review console, `raiden view`)."""
    if settings.s3_bucket is None:
        return configured_store(None, None, settings.data_dir)
    from raiden_platform.storage.s3 import S3ObjectStore, make_s3_client

    client = make_s3_client(settings.s3_endpoint_url, total_attempts=settings.s3_max_attempts)
    return S3ObjectStore(client, settings.s3_bucket)
