"""The claim's heartbeat: while a worker processes an episode, `claimed_at` is refreshed well
inside the claim TTL, so only a worker that really stopped (killed, machine gone) has its claim
expire and taken over."""

from __future__ import annotations

import logging
import threading
import uuid
from types import TracebackType

from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

from raiden_platform.db.engine import session_scope
from raiden_platform.db.processing import touch_claim
from raiden_platform.errors import RaidenError

logger = logging.getLogger(__name__)

MAX_INTERVAL_S = 60.0


def heartbeat_interval(claim_ttl_s: float) -> float:
    """A quarter of the TTL (at most a minute): three beats can be missed before it expires."""
    return min(MAX_INTERVAL_S, claim_ttl_s / 4)


class ClaimHeartbeat:
    """A daemon thread touching the claim on `episode_id` (or, when None, on every episode
    `worker` holds: a sweep's claims waiting for their turn); `lost` is set once the worker
    holds nothing any more."""

    def __init__(
        self,
        sessions: sessionmaker[Session],
        episode_id: uuid.UUID | None,
        worker: str,
        interval_s: float,
    ) -> None:
        self.sessions = sessions
        self.episode_id = episode_id
        self.worker = worker
        self.interval_s = interval_s
        self.lost = threading.Event()
        self._stop = threading.Event()
        name = f"claim-{str(episode_id)[:8] if episode_id else worker}"
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def __enter__(self) -> ClaimHeartbeat:
        self._thread.start()
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self._stop.set()
        self._thread.join(timeout=10)

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            try:
                with session_scope(self.sessions) as session:
                    held = touch_claim(session, self.episode_id, self.worker)
            except (SQLAlchemyError, RaidenError) as exc:  # the DB may be back next time
                logger.warning("claim heartbeat for %s failed: %s", self.episode_id, exc)
                continue
            if not held and self.episode_id is not None:
                logger.warning("%s lost its claim on episode %s", self.worker, self.episode_id)
                self.lost.set()
                return
