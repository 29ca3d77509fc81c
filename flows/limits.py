"""Prefect concurrency limits the flows rely on, created when missing (the flows acquire them
with `strict=True`, so a missing limit fails loudly instead of not limiting)."""

from __future__ import annotations

import logging

from prefect.client.orchestration import get_client
from prefect.client.schemas.actions import GlobalConcurrencyLimitCreate
from prefect.exceptions import ObjectAlreadyExists, ObjectNotFound

logger = logging.getLogger(__name__)


def ensure_gpu_limit(name: str, slots: int) -> None:
    """Create the global concurrency limit `name` with `slots` if it does not exist. An
    existing limit is left as it is: an operator may have changed it on purpose."""
    with get_client(sync_client=True) as client:
        try:
            client.read_global_concurrency_limit_by_name(name)
            return
        except ObjectNotFound:
            pass
        try:
            client.create_global_concurrency_limit(
                GlobalConcurrencyLimitCreate(name=name, limit=slots)
            )
        except ObjectAlreadyExists:  # another worker on this host made it first
            return
    logger.info("created the concurrency limit %s with %d slot(s)", name, slots)
