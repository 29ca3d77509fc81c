"""The Prefect global concurrency limits the flows enforce, wherever a run comes from (an event,
a sweep's subflows, `reprocess`, `raiden process`) and on whichever worker it runs:

- `raiden-episodes` (`episode_concurrency` slots): one slot per episode being processed,
  held from the claim's first stage to its end;
- `raiden-sweep` (one slot): a sweep that finds another one running does nothing;
- `zed-gpu-<host>` (`zed_gpu_slots`): ZED conversions on one worker's GPU.

They are acquired with `strict=True`, so a missing limit fails loudly instead of not
limiting; each is created when missing. `raiden serve` sets `raiden-episodes` to the settings'
value; otherwise an existing limit is left as it is (an operator may have changed it).
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import AbstractContextManager, ExitStack, contextmanager

from prefect import get_run_logger
from prefect.client.orchestration import get_client
from prefect.client.schemas.actions import (
    GlobalConcurrencyLimitCreate,
    GlobalConcurrencyLimitUpdate,
)
from prefect.concurrency.sync import concurrency
from prefect.exceptions import ObjectAlreadyExists, ObjectNotFound

logger = logging.getLogger(__name__)

EPISODE_LIMIT = "raiden-episodes"
SWEEP_LIMIT = "raiden-sweep"
#: How long an episode waits for a slot before its run fails (its claim is kept alive meanwhile).
EPISODE_WAIT_S = 24 * 3600.0
#: How long a sweep waits for the sweep slot before it concludes another sweep is running.
SWEEP_WAIT_S = 2.0
#: A holder that died (worker killed) frees its slot this long after its last renewal; a live
#: holder renews its lease in the background.
LEASE_S = 120.0


def ensure_limit(name: str, slots: int, *, reset: bool = False) -> None:
    """Create the global concurrency limit `name` with `slots` if it does not exist; with
    `reset`, also set an existing one to `slots`."""
    with get_client(sync_client=True) as client:
        try:
            found = client.read_global_concurrency_limit_by_name(name)
        except ObjectNotFound:
            pass
        else:
            if reset and found.limit != slots:
                client.update_global_concurrency_limit(
                    name, GlobalConcurrencyLimitUpdate(limit=slots)
                )
                logger.info("set the concurrency limit %s to %d slot(s)", name, slots)
            return
        try:
            client.create_global_concurrency_limit(
                GlobalConcurrencyLimitCreate(name=name, limit=slots)
            )
        except ObjectAlreadyExists:  # another worker made it first
            return
    logger.info("created the concurrency limit %s with %d slot(s)", name, slots)


def ensure_gpu_limit(name: str, slots: int) -> None:
    ensure_limit(name, slots)


@contextmanager
def episode_slot(slots: int, label: str) -> Iterator[None]:
    """Hold one slot of `raiden-episodes` (created with `slots` if missing) for the block;
    when none is free, say so once (in the run's log) and wait. Inside a flow run only."""
    ensure_limit(EPISODE_LIMIT, slots)
    if _all_taken(EPISODE_LIMIT):
        get_run_logger().info("%s waits for a free slot of %s (every slot is processing an "
                              "episode)", label, EPISODE_LIMIT)  # fmt: skip
    with _slot(EPISODE_LIMIT, EPISODE_WAIT_S):
        yield


@contextmanager
def sole_sweep() -> Iterator[bool]:
    """Hold the one `raiden-sweep` slot for the block and yield True, or yield False when
    another sweep holds it."""
    ensure_limit(SWEEP_LIMIT, 1)
    with ExitStack() as stack:
        # Looked at first: a timed-out acquisition is logged by Prefect as an error.
        held = not _all_taken(SWEEP_LIMIT)
        if held:
            try:
                stack.enter_context(_slot(SWEEP_LIMIT, SWEEP_WAIT_S))
            except TimeoutError:  # another sweep took it a moment ago
                held = False
        yield held


def _all_taken(name: str) -> bool:
    with get_client(sync_client=True) as client:
        found = client.read_global_concurrency_limit_by_name(name)
    return found.active_slots >= found.limit


def _slot(name: str, timeout_s: float) -> AbstractContextManager[None]:
    return concurrency(name, occupy=1, strict=True, timeout_seconds=timeout_s,
                       lease_duration=LEASE_S, raise_on_lease_renewal_failure=False)  # fmt: skip
