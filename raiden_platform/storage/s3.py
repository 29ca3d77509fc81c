"""S3ObjectStore: objects in an S3 bucket (AWS, MinIO, moto) through a boto3 client.

The client is built at the edge (`make_s3_client`) and passed in; credentials come only from
boto3's standard chain and never appear in logs or errors.

How an upload is checked:

- Every object carries our full-file SHA-256 (hex) in its metadata (`x-amz-meta-sha256`).
  That is what skip-if-identical compares for multipart objects, whose S3 checksum is
  COMPOSITE (a SHA-256 of the part SHA-256s), not the file's.
- Below the multipart threshold: one PutObject with `ChecksumAlgorithm=SHA256`. botocore
  hashes the bytes it sends, S3 rejects the request if they arrive different, and the
  response carries that checksum, which must equal the declared one. That answer comes from
  the server and covers the whole object, so no extra HEAD is spent on small files.
- From the threshold up: s3transfer's multipart upload (TransferConfig) with per-part SHA-256
  checksums. While it uploads, the local file is hashed once more (whole-file and per-part
  digests): the whole must equal the declared SHA-256, and afterwards a HEAD must show the
  size, our metadata and the composite checksum those parts give.
- An object that fails verification is deleted, so a retry never skips it as identical.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import logging
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING

import boto3
from boto3.exceptions import Boto3Error
from boto3.s3.transfer import TransferConfig
from botocore.config import Config
from botocore.exceptions import BotoCoreError, ClientError, NoCredentialsError
from s3transfer.utils import ChunksizeAdjuster

from raiden_platform.atomic_files import atomic_writer, sha256_stream
from raiden_platform.errors import (
    ChecksumMismatchError,
    NotFoundError,
    StorageError,
    UploadError,
)
from raiden_platform.storage.base import (
    HASH_BLOCK_BYTES,
    TEMP_PREFIX,
    ByteProgress,
    ObjectInfo,
    ObjectStore,
    PutResult,
    check_key,
    check_sha256,
)

if TYPE_CHECKING:
    from mypy_boto3_s3 import S3Client
    from mypy_boto3_s3.type_defs import HeadObjectOutputTypeDef

logger = logging.getLogger(__name__)

MIB = 1 << 20
DEFAULT_PART_BYTES = 8 * MIB
DEFAULT_MAX_CONCURRENCY = 4  # parts in flight per file; enough to fill a lab uplink
SHA256_METADATA = "sha256"  # sent as x-amz-meta-sha256
_BOTO_ERRORS = (BotoCoreError, ClientError, Boto3Error)


def default_transfer_config() -> TransferConfig:
    return TransferConfig(
        multipart_threshold=DEFAULT_PART_BYTES,
        multipart_chunksize=DEFAULT_PART_BYTES,
        max_concurrency=DEFAULT_MAX_CONCURRENCY,
        use_threads=True,
    )


def make_s3_client(
    endpoint_url: str | None,
    region: str | None = None,
    *,
    total_attempts: int = 5,
    max_pool_connections: int = 16,
) -> S3Client:
    """A client on its own boto3 session (no shared default session), with standard retries.
    Credentials come from boto3's chain: environment, ~/.aws, instance role. A custom
    endpoint (MinIO, moto) gets path-style addressing."""
    config = Config(
        retries={"mode": "standard", "total_max_attempts": total_attempts},
        connect_timeout=10,
        read_timeout=120,
        max_pool_connections=max_pool_connections,
        s3={"addressing_style": "path" if endpoint_url else "auto"},
    )
    session = boto3.session.Session()
    return session.client("s3", endpoint_url=endpoint_url, region_name=region, config=config)


def _reason(exc: BaseException) -> str:
    """A one-line cause built from the error code and server message only: never request
    headers or signatures, so no credential can leak through it."""
    if isinstance(exc, Boto3Error) and isinstance(exc.__cause__, ClientError):
        exc = exc.__cause__  # S3UploadFailedError wraps the ClientError that explains it
    if isinstance(exc, ClientError):
        error = exc.response.get("Error", {})
        status = exc.response.get("ResponseMetadata", {}).get("HTTPStatusCode", "?")
        return f"{error.get('Code', 'error')} (HTTP {status}): {error.get('Message', '')}".strip()
    if isinstance(exc, NoCredentialsError):
        return "no AWS credentials found (boto3 looks in the environment, ~/.aws, instance role)"
    return f"{type(exc).__name__}: {exc}"


def _is_not_found(exc: ClientError) -> bool:
    status = exc.response.get("ResponseMetadata", {}).get("HTTPStatusCode")
    return status == 404 or exc.response.get("Error", {}).get("Code") in ("404", "NoSuchKey")


def _b64_to_hex(value: str) -> str:
    try:
        return base64.b64decode(value, validate=True).hex()
    except (binascii.Error, ValueError):
        return value  # not base64: compare it as is, so it can only mismatch


def _hex_to_b64(value: str) -> str:
    return base64.b64encode(bytes.fromhex(value)).decode()


def _hash_for_multipart(path: Path, part_bytes: int) -> tuple[str, str]:
    """(whole-file SHA-256 hex, S3's COMPOSITE SHA-256 base64 for these part boundaries)."""
    whole = hashlib.sha256()
    part_digests = bytearray()
    with path.open("rb") as handle:
        while True:
            part = hashlib.sha256()
            left = part_bytes
            while left and (block := handle.read(min(HASH_BLOCK_BYTES, left))):
                whole.update(block)
                part.update(block)
                left -= len(block)
            if left == part_bytes:
                break  # end of file
            part_digests += part.digest()
    return whole.hexdigest(), base64.b64encode(hashlib.sha256(part_digests).digest()).decode()


class S3ObjectStore(ObjectStore):
    """Objects in `bucket`. `transfer_config` defaults to 8 MiB parts, 4 in flight."""

    def __init__(
        self, client: S3Client, bucket: str, *, transfer_config: TransferConfig | None = None
    ) -> None:
        if not bucket:
            raise ValueError("an S3 object store needs a bucket name")
        self._client = client
        self.bucket = bucket
        self._config = transfer_config if transfer_config is not None else default_transfer_config()

    def __repr__(self) -> str:
        return f"S3ObjectStore(bucket={self.bucket!r})"

    def uri(self, key: str) -> str:
        return f"s3://{self.bucket}/{check_key(key)}"

    def put_file(
        self,
        local_path: Path,
        key: str,
        *,
        sha256: str,
        progress: ByteProgress | None = None,
        check_existing: bool = True,
    ) -> PutResult:
        uri = self.uri(key)
        expected = check_sha256(sha256)
        size_bytes = local_path.stat().st_size
        if check_existing and self.head(key) == ObjectInfo(key, size_bytes, expected):
            logger.debug("%s is already stored with sha256 %s; skipped", uri, expected)
            return PutResult(key, uri, size_bytes, expected, skipped=True)
        if size_bytes < self._config.multipart_threshold:
            self._put_single(local_path, key, expected, progress)
        else:
            self._put_multipart(local_path, key, expected, size_bytes, progress)
        logger.debug("uploaded %s (%d bytes, sha256 %s)", uri, size_bytes, expected)
        return PutResult(key, uri, size_bytes, expected, skipped=False)

    def _put_single(
        self, local_path: Path, key: str, expected: str, progress: ByteProgress | None
    ) -> None:
        with local_path.open("rb") as body:
            try:
                response = self._client.put_object(
                    Bucket=self.bucket, Key=key, Body=body, ChecksumAlgorithm="SHA256",
                    Metadata={SHA256_METADATA: expected},
                )  # fmt: skip
            except _BOTO_ERRORS as exc:
                raise UploadError(
                    f"upload of {self.uri(key)} failed: {_reason(exc)}", key=key, bucket=self.bucket
                ) from exc
            size_bytes = os.fstat(body.fileno()).st_size
        if progress is not None:
            progress(size_bytes)
        confirmed = response.get("ChecksumSHA256")
        if confirmed is None:
            logger.warning("%s: the server confirmed no checksum; checking with HEAD", self.bucket)
            self._verify_stored(key, size_bytes, expected, composite_b64=None)
            return
        actual = _b64_to_hex(confirmed)
        if actual != expected:
            self._delete_quietly(key)
            raise ChecksumMismatchError(
                f"{local_path} has sha256 {actual} as sent to {self.uri(key)}, not the declared "
                f"{expected}; the object was removed",
                key=key, bucket=self.bucket, expected=expected, actual=actual,
                found_in="local file",
            )  # fmt: skip

    def _put_multipart(
        self,
        local_path: Path,
        key: str,
        expected: str,
        size_bytes: int,
        progress: ByteProgress | None,
    ) -> None:
        part_bytes = ChunksizeAdjuster().adjust_chunksize(
            self._config.multipart_chunksize, size_bytes
        )
        # Hash the local file while it uploads: hashing is CPU, uploading mostly waits on the
        # network, so the check costs little wall time.
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="raiden-sha256") as pool:
            hashing = pool.submit(_hash_for_multipart, local_path, part_bytes)
            try:
                self._client.upload_file(
                    str(local_path), self.bucket, key, Config=self._config, Callback=progress,
                    ExtraArgs={
                        "ChecksumAlgorithm": "SHA256", "Metadata": {SHA256_METADATA: expected}
                    },
                )  # fmt: skip
            except _BOTO_ERRORS as exc:
                raise UploadError(
                    f"upload of {self.uri(key)} failed: {_reason(exc)}", key=key, bucket=self.bucket
                ) from exc
            actual, composite_b64 = hashing.result()
        if actual != expected:
            self._delete_quietly(key)
            raise ChecksumMismatchError(
                f"{local_path} has sha256 {actual}, not the declared {expected}; the object "
                f"sent to {self.uri(key)} was removed",
                key=key, bucket=self.bucket, expected=expected, actual=actual,
                found_in="local file",
            )  # fmt: skip
        self._verify_stored(key, size_bytes, expected, composite_b64)

    def _verify_stored(
        self, key: str, size_bytes: int, expected: str, composite_b64: str | None
    ) -> None:
        """HEAD the new object: size, our metadata and (when the server reports it) S3's own
        checksum must all agree; otherwise remove it and raise ChecksumMismatchError."""
        response = self._head_object(key)
        if response is None:
            raise UploadError(
                f"{self.uri(key)} is missing right after its upload", key=key, bucket=self.bucket
            )
        recorded = response.get("Metadata", {}).get(SHA256_METADATA, "")
        server_checksum = response.get("ChecksumSHA256")
        problem, actual = None, recorded
        if response["ContentLength"] != size_bytes:
            problem = f"it has {response['ContentLength']} bytes, not {size_bytes}"
        elif recorded != expected:
            problem = f"its recorded sha256 is {recorded or 'missing'}, not {expected}"
        elif server_checksum is None:
            logger.warning("%s reports no SHA-256; verified size and metadata", self.bucket)
        else:
            # The composite may come with a "-<parts>" suffix (AWS) or without (moto).
            wanted = composite_b64 if composite_b64 is not None else _hex_to_b64(expected)
            if server_checksum.split("-", 1)[0] != wanted:
                problem = f"S3 computed checksum {server_checksum}, expected {wanted}"
                actual = server_checksum
        if problem is not None:
            self._delete_quietly(key)
            raise ChecksumMismatchError(
                f"{self.uri(key)} failed verification after upload: {problem}; it was removed",
                key=key, bucket=self.bucket, expected=expected, actual=actual,
                found_in="stored object",
            )  # fmt: skip

    def _delete_quietly(self, key: str) -> None:
        try:
            self._client.delete_object(Bucket=self.bucket, Key=key)
        except _BOTO_ERRORS as exc:
            logger.error("could not remove unverified %s: %s", self.uri(key), _reason(exc))

    def _head_object(self, key: str) -> HeadObjectOutputTypeDef | None:
        try:
            return self._client.head_object(Bucket=self.bucket, Key=key, ChecksumMode="ENABLED")
        except ClientError as exc:
            if _is_not_found(exc):
                return None
            raise StorageError(
                f"cannot look up {self.uri(key)}: {_reason(exc)}", key=key, bucket=self.bucket
            ) from exc
        except (BotoCoreError, Boto3Error) as exc:
            raise StorageError(
                f"cannot look up {self.uri(key)}: {_reason(exc)}", key=key, bucket=self.bucket
            ) from exc

    def head(self, key: str) -> ObjectInfo | None:
        response = self._head_object(check_key(key))
        if response is None:
            return None
        return ObjectInfo(key, response["ContentLength"], _known_sha256(response))

    def get_file(self, key: str, local_path: Path) -> None:
        info = self.head(key)
        if info is None:
            raise NotFoundError("object", self.uri(key))
        try:
            with atomic_writer(local_path, "w+b", temp_prefix=TEMP_PREFIX) as handle:
                try:
                    self._client.download_fileobj(self.bucket, key, handle, Config=self._config)
                except _BOTO_ERRORS as exc:
                    raise StorageError(
                        f"download of {self.uri(key)} failed: {_reason(exc)}",
                        key=key, bucket=self.bucket,
                    ) from exc  # fmt: skip
                handle.seek(0)
                actual = sha256_stream(handle)
                if info.sha256 is not None and actual != info.sha256:
                    raise ChecksumMismatchError(
                        f"{self.uri(key)} downloaded with sha256 {actual}, but {info.sha256} was "
                        "recorded for it",
                        key=key, bucket=self.bucket, expected=info.sha256, actual=actual,
                        found_in="stored object",
                    )  # fmt: skip
        except OSError as exc:
            raise StorageError(f"cannot write {local_path}: {exc}", key=key) from exc

    def list(self, prefix: str) -> list[ObjectInfo]:
        found: list[ObjectInfo] = []
        try:
            for page in self._client.get_paginator("list_objects_v2").paginate(
                Bucket=self.bucket, Prefix=prefix
            ):
                found.extend(
                    ObjectInfo(item["Key"], item["Size"], None) for item in page.get("Contents", [])
                )
        except _BOTO_ERRORS as exc:
            raise StorageError(
                f"cannot list s3://{self.bucket}/{prefix}: {_reason(exc)}", bucket=self.bucket
            ) from exc
        return sorted(found, key=lambda info: info.key)


def _known_sha256(response: HeadObjectOutputTypeDef) -> str | None:
    """The file's SHA-256 if the object tells it: S3's own checksum for a single-part object
    (its ETag has no "-<parts>"), else the one we recorded in the metadata."""
    checksum = response.get("ChecksumSHA256")
    if checksum and "-" not in response.get("ETag", "-") and "-" not in checksum:
        digest = _b64_to_hex(checksum)
        if len(digest) == 64:
            return digest
    try:
        return check_sha256(response.get("Metadata", {}).get(SHA256_METADATA, ""))
    except ValueError:
        return None
