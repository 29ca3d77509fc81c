"""The simulated followers' true joint states over the last second, in shared memory: what
the sim cameras draw the arms from.

The motor simulator writes each follower motor's position every time it answers, with the
host time it held it (`FollowerStateWriter`); a sim camera asks for the joints at a frame's
capture instant (`FollowerStates.captured_at`) and gets each motor's position interpolated
between the two answers around it, waiting for the followers' next cycle if the instant is
newer than their last answer (a real camera's frame, too, reaches the host some
milliseconds after its exposure). So what a frame shows is the arm at its capture instant,
however late the camera's thread runs (a camera is at most TRANSFER_BUFFER_FRAMES late, half
a second; the rings hold a second at 1 kHz), and not the drivers' feedback moved on by its
velocity. The block is shared between the drivers' process (which makes it), the motor
simulator (in it or in a child) and camera processes, by name.

Layout: `RINGS` rings, one per side and motor (`SIDES` x 7, left first). The block holds
the rings' write counts (`RINGS` int64), then their host times (`RINGS` x `SLOTS` int64 ns),
then their positions (`RINGS` x `SLOTS` float64: radians, the gripper as 0 closed .. 1 open,
as the cameras' joint vectors hold it); a ring's entry i is in slot i % SLOTS. The one writer
of a ring stores a slot and then bumps the count; a reader uses only the newest
`SLOTS - MARGIN` entries and checks the count again after reading, so a slot is never read
while it is being written. That check assumes the writer's stores become visible to other
cores in program order, and a reader's loads are not reordered either: true on x86-64 (TSO;
numpy and CPython issue plain loads and stores, no fences). On a weakly ordered CPU (ARM)
the count could be seen before the slot: it would need barriers.

A frame for which some motor had not answered past its capture instant when it was drawn (a
timeout after MAX_WAIT_S, or a motor not cycling: stopped, or starved past IDLE_NS) shows
that motor at its last answer: `FollowerStates.wait_past` says so, and the block's
`timeouts` and `held_captures` count them (per process).
"""

from __future__ import annotations

import logging
import threading
import time
from multiprocessing.shared_memory import SharedMemory

import numpy as np
import numpy.typing as npt

from raiden_platform.devices.config import gripper_fraction
from raiden_platform.devices.sim.scene import JOINTS_PER_ARM
from raiden_platform.devices.sim.world import SIDES

logger = logging.getLogger(__name__)
Float64Array = npt.NDArray[np.float64]
SLOTS = 1024
MARGIN = 64
#: Entries read first: 64 answers, 64 ms at 1 kHz, a quarter of a second at 250 Hz.
RECENT = 64
RINGS = len(SIDES) * JOINTS_PER_ARM
_READ_ATTEMPTS = 3
#: How long a camera waits at most for the followers to answer past its capture instant.
MAX_WAIT_S = 0.03
#: A motor whose newest answer is older than this is not cycling: nothing to wait for.
IDLE_NS = 50_000_000
POLL_NS = 500_000


class FollowerStates:
    """The rings in a shared-memory block: `create()` one, `attach(name)` to it elsewhere."""

    def __init__(self, memory: SharedMemory, owner: bool) -> None:
        self.memory, self._owner = memory, owner
        buffer = memory.buf
        self._counts = np.ndarray((RINGS,), dtype=np.int64, buffer=buffer)
        offset = self._counts.nbytes
        self._times = np.ndarray((RINGS, SLOTS), dtype=np.int64, buffer=buffer, offset=offset)
        offset += self._times.nbytes
        self._values = np.ndarray((RINGS, SLOTS), dtype=np.float64, buffer=buffer, offset=offset)
        self._counter_lock = threading.Lock()
        #: `captured_at` calls that gave up waiting after MAX_WAIT_S.
        self.timeouts = 0
        #: `captured_at` calls that drew some motor at its last answer before the instant
        #: (a timeout, or a motor not cycling): the frame is not exactly the arm's state.
        self.held_captures = 0

    @classmethod
    def create(cls) -> FollowerStates:
        size = RINGS * 8 * (1 + 2 * SLOTS)
        states = cls(SharedMemory(create=True, size=size), owner=True)
        states._counts[:] = 0
        return states

    @classmethod
    def attach(cls, name: str) -> FollowerStates:
        return cls(SharedMemory(name), owner=False)

    @property
    def name(self) -> str:
        return self.memory.name

    def close(self) -> None:
        """Detach; the block's creator also frees it (the name first, so it is gone even if
        closing the mapping fails)."""
        if self.held_captures:
            logger.info("follower states: %d frames drawn with a motor held at its last answer"
                        " (%d waits timed out)", self.held_captures, self.timeouts)  # fmt: skip
        del self._counts, self._times, self._values
        try:
            if self._owner:
                self.memory.unlink()
        finally:
            self.memory.close()

    def record(self, ring: int, host_ns: int, value: float) -> None:
        """One ring's writer: `value` held at `host_ns` (later than the ring's last)."""
        count = int(self._counts[ring])
        slot = count % SLOTS
        self._times[ring, slot] = host_ns
        self._values[ring, slot] = value
        self._counts[ring] = count + 1

    def newest_ns(self, now_ns: int) -> int | None:
        """The latest instant every cycling motor has answered past (None: none is cycling).
        A motor is cycling when it answered within IDLE_NS of `now_ns`: one that stopped
        (its arm stopped, a fault) must not hold the others' frames back."""
        latest = self._latest_answers()
        cycling = latest[latest >= now_ns - IDLE_NS]
        return int(cycling.min()) if len(cycling) else None

    def answered_past(self, host_ns: int) -> bool:
        """Every motor that ever answered has answered at or after `host_ns`."""
        return bool(np.all(self._latest_answers() >= host_ns))

    def _latest_answers(self) -> npt.NDArray[np.int64]:
        """The host time of each ring's newest entry, for the rings written at all."""
        counts = self._counts.copy()
        written = np.flatnonzero(counts)
        latest: npt.NDArray[np.int64] = self._times[written, (counts[written] - 1) % SLOTS]
        return latest

    def wait_past(self, host_ns: int) -> bool:
        """Wait until every cycling motor has answered past `host_ns` (at most MAX_WAIT_S;
        not at all while the followers are not cycling, `newest_ns`). True when every motor
        has (`answered_past`): joints read now are interpolated there for all of them."""
        deadline_ns = time.monotonic_ns() + round(MAX_WAIT_S * 1e9)
        while True:
            now_ns = time.time_ns()
            newest = self.newest_ns(now_ns)
            if newest is None or newest >= host_ns:
                break
            left_ns = deadline_ns - time.monotonic_ns()
            if left_ns <= 0:
                with self._counter_lock:
                    self.timeouts += 1
                break
            time.sleep(min(max(host_ns - now_ns, 0) + POLL_NS, left_ns) / 1e9)
        return self.answered_past(host_ns)

    def captured_at(self, host_ns: int) -> Float64Array:
        """The joints a camera capturing at `host_ns` sees (`joints_at`), once every motor
        has answered past that instant (`wait_past`), so they are interpolated there rather
        than held at the last answer: a frame due now waits for the followers' next cycle.
        One drawn with some motor held is counted (`held_captures`)."""
        if not self.wait_past(host_ns):
            with self._counter_lock:
                self.held_captures += 1
        return self.joints_at(host_ns)

    def joints_at(self, host_ns: int) -> Float64Array:
        """Both followers' joints (7 per arm, left first) at `host_ns`: each motor's position
        interpolated between its answers around it, the nearest one outside them, zeros for
        a motor that never answered."""
        for _ in range(_READ_ATTEMPTS):
            counts = self._counts.copy()
            # The newest RECENT entries cover a frame on time; a late one reads further back.
            for window in (RECENT, SLOTS - MARGIN):
                kept = min(int(counts.max()), window)
                if kept == 0:
                    return np.zeros(RINGS)
                order = (counts[:, None] - kept + np.arange(kept)) % SLOTS  # oldest first
                times = np.take_along_axis(self._times, order, axis=1)
                older = counts > kept  # rings with entries before the window
                if kept == SLOTS - MARGIN or not np.any(older & (times[:, 0] > host_ns)):
                    break
            values = np.take_along_axis(self._values, order, axis=1)
            if int((self._counts - counts).max()) < MARGIN:
                return _interpolate(times, values, np.minimum(counts, kept), host_ns)
        raise RuntimeError("follower states: the simulator kept overwriting what was read")


def _interpolate(times: npt.NDArray[np.int64], values: Float64Array,
                 valid: npt.NDArray[np.int64], host_ns: int) -> Float64Array:  # fmt: skip
    """Per ring, `values` at `host_ns` from its newest `valid` entries (the row's last ones)."""
    kept = times.shape[1]
    first = kept - valid  # the oldest valid entry of each ring
    columns = np.arange(kept)
    before = ((times <= host_ns) & (columns >= first[:, None])).sum(axis=1)  # valid entries <= t
    rows = np.arange(len(times))
    hi = np.clip(first + before, first, kept - 1)
    lo = np.clip(hi - 1, first, kept - 1)
    t0 = times[rows, lo]
    # Differences in int64 first: as float64, host nanoseconds are only 256 ns apart.
    span = (times[rows, hi] - t0).astype(np.float64)
    since = (host_ns - t0).astype(np.float64)
    v0, v1 = values[rows, lo], values[rows, hi]
    w = np.where(span > 0, np.clip(since / np.where(span > 0, span, 1.0), 0.0, 1.0), 0.0)
    out: Float64Array = np.where(valid > 0, v0 + (v1 - v0) * w, 0.0)
    return out


class FollowerStateWriter:
    """One simulated follower's side of the rings: its motors' positions as they answer."""

    def __init__(self, states: FollowerStates, side: str, gripper_rad: tuple[float, float]
                 ) -> None:  # fmt: skip
        """`gripper_rad`: the gripper motor's (closed, open) positions."""
        self.states = states
        self._first_ring = SIDES.index(side) * JOINTS_PER_ARM
        self._closed, self._open = gripper_rad

    def record(self, motor_id: int, host_ns: int, position_rad: float) -> None:
        if not 1 <= motor_id <= JOINTS_PER_ARM:
            return
        value = position_rad
        if motor_id == JOINTS_PER_ARM:  # the gripper, as a fraction open
            value = gripper_fraction(position_rad, self._closed, self._open)
        self.states.record(self._first_ring + motor_id - 1, host_ns, value)
