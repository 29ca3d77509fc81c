"""How an operator starts and stops episodes and gives verdicts.

`ScriptedControls` runs fixed-length episodes with a preset verdict (automation, the demo,
tests). `OperatorControls` takes the leader handle's buttons (top: start/stop, then top =
success, bottom = failure; bottom while recording stops the episode as a failure), keys from a
terminal (Enter: start/stop; s/f/p: verdict; q: quit; e: soft e-stop) and the optional foot
pedal (left: start/stop; middle: success, right: failure, which while recording also stop the
episode).
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Protocol

from raiden_platform.db.states import Verdict
from raiden_platform.devices.config import PedalConfig
from raiden_platform.devices.foot_pedal import FootPedal, Pedal, open_foot_pedal
from raiden_platform.errors import EmergencyStop


class EpisodeControls(Protocol):
    def wait_start(self, abort: threading.Event) -> bool:
        """Block until the operator starts an episode; False to end the session."""

    def wait_stop(self, abort: threading.Event) -> None:
        """Block until the operator stops the episode (or `abort` is set)."""

    def verdict(self) -> Verdict:
        """Ask for the verdict; cameras and robot data have stopped by now."""


class ScriptedControls:
    def __init__(self, episodes: int, duration_s: float, verdict: Verdict = Verdict.PENDING,
                 pause_s: float = 0.0) -> None:  # fmt: skip
        self.remaining = episodes
        self.duration_s = duration_s
        self._verdict = verdict
        self.pause_s = pause_s

    def add_episode(self) -> None:
        """One more episode than asked for (a take to record again)."""
        self.remaining += 1

    def wait_start(self, abort: threading.Event) -> bool:
        if self.remaining <= 0 or abort.is_set():
            return False
        self.remaining -= 1
        return not abort.wait(self.pause_s) if self.pause_s else True

    def wait_stop(self, abort: threading.Event) -> None:
        abort.wait(self.duration_s)

    def verdict(self) -> Verdict:
        return self._verdict


ButtonReader = Callable[[], tuple[bool, bool]]  # (top, bottom) held on any leader
KeyReader = Callable[[float], str | None]  # one key within the timeout, or None

VERDICT_KEYS = {"s": Verdict.SUCCESS, "f": Verdict.FAILURE, "p": Verdict.PENDING}
#: At any prompt: the followers hold where they are, then go home, and the session ends.
ESTOP_KEYS = ("e", "E")
START_STOP = ("top", "\n", "\r", " ", "pedal_left")
#: During recording these stop the episode and give its verdict at once, as upstream does: the
#: operator's hands are on the leaders, and a take that went wrong needs no second decision.
#: The top button cannot do the same for success: it is the plain stop.
STOP_WITH_VERDICT = {
    "bottom": (Verdict.FAILURE, "the bottom button"),
    "pedal_middle": (Verdict.SUCCESS, "the middle pedal"),
    "pedal_right": (Verdict.FAILURE, "the right pedal"),
}


class OperatorControls:
    """Buttons, keys and the foot pedal, whichever comes first. Buttons act on their rising
    edge; pedal presses arrive from the pedal's thread through a queue (`press_pedal`)."""

    def __init__(self, buttons: ButtonReader | None, keys: KeyReader | None,
                 verdict_timeout_s: float = 30.0, poll_s: float = 0.02,
                 on_prompt: Callable[[str], None] = lambda message: None) -> None:  # fmt: skip
        self.on_prompt = on_prompt
        self.buttons = buttons
        self.keys = keys
        self.verdict_timeout_s = verdict_timeout_s
        self.poll_s = poll_s
        self._previous = (False, False)
        self.quit_requested = False
        #: The attached pedal, so prompts mention it only while it works (it may be unplugged).
        self.pedal: FootPedal | None = None
        self._pedal_presses: queue.Queue[Pedal] = queue.Queue()
        #: The verdict given by the input that stopped the episode, and which input that was.
        self._forced_verdict: tuple[Verdict, str] | None = None

    def press_pedal(self, pedal: Pedal) -> None:
        """A pedal went down; called from the pedal's thread, so it only enqueues."""
        self._pedal_presses.put(pedal)

    @property
    def _has_pedal(self) -> bool:
        return self.pedal is not None and self.pedal.is_running

    def _edges(self) -> tuple[bool, bool]:
        if self.buttons is None:
            return False, False
        now = self.buttons()
        edges = (now[0] and not self._previous[0], now[1] and not self._previous[1])
        self._previous = now
        return edges

    def _pedal_event(self, wait_s: float) -> str | None:
        try:
            pedal = self._pedal_presses.get(block=wait_s > 0, timeout=wait_s)
        except queue.Empty:
            return None
        return f"pedal_{pedal.value}"

    def _next_event(self, abort: threading.Event, timeout_s: float | None = None) -> str | None:
        """'top', 'bottom', 'pedal_<left|middle|right>' or a key; None on abort or timeout.
        Raises EmergencyStop for the e-stop key, whatever the prompt."""
        event = self._next_input(abort, timeout_s)
        if event in ESTOP_KEYS:
            raise EmergencyStop("soft e-stop by the operator (the e key)")
        return event

    def _next_input(self, abort: threading.Event, timeout_s: float | None) -> str | None:
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while not abort.is_set():
            if deadline is not None and time.monotonic() > deadline:
                return None
            top, bottom = self._edges()
            if top:
                return "top"
            if bottom:
                return "bottom"
            pedal = self._pedal_event(0)
            if pedal is not None:
                return pedal
            key = self.keys(self.poll_s) if self.keys is not None else None
            if key is not None:
                return key
            if self.keys is None:
                # Without a terminal, wait on the pedal queue instead of sleeping, so a
                # press answers at once; the buttons are read again after poll_s.
                pedal = self._pedal_event(self.poll_s)
                if pedal is not None:
                    return pedal
        return None

    def wait_start(self, abort: threading.Event) -> bool:
        # Presses made while the last episode was being saved are stale: starting a new
        # episode from one would surprise the operator.
        while self._pedal_event(0) is not None:
            pass
        self._forced_verdict = None
        pedal = ", the left pedal" if self._has_pedal else ""
        self.on_prompt(f"ready: start an episode with the top button{pedal} or Enter "
                       "(q quits, e: e-stop)")  # fmt: skip
        while True:
            event = self._next_event(abort)
            if event is None or event == "q":
                self.quit_requested = event == "q"
                return False
            if event in START_STOP:
                return True

    def wait_stop(self, abort: threading.Event) -> None:
        pedal = (", the left pedal or Enter (bottom button or right pedal: stop as failure, "
                 "middle pedal: stop as success)" if self._has_pedal
                 else " or Enter (bottom button: stop as failure)")  # fmt: skip
        self.on_prompt(f"recording: stop with the top button{pedal}; e: e-stop")
        while True:
            event = self._next_event(abort)
            if event is None or event in START_STOP:
                return
            if event in STOP_WITH_VERDICT:
                self._forced_verdict = STOP_WITH_VERDICT[event]
                return

    def verdict(self) -> Verdict:
        if self._forced_verdict is not None:
            (verdict, given_by), self._forced_verdict = self._forced_verdict, None
            self.on_prompt(f"verdict: {verdict.value} (given by {given_by}, which stopped it)")
            return verdict
        middle, right = (", middle pedal", ", right pedal") if self._has_pedal else ("", "")
        self.on_prompt(f"verdict: top button{middle} or s = success, bottom button{right} or "
                       "f = failure, p = pending")  # fmt: skip
        never = threading.Event()
        while True:
            event = self._next_event(never, self.verdict_timeout_s)
            if event is None:
                return Verdict.PENDING
            if event in ("top", "pedal_middle"):
                return Verdict.SUCCESS
            if event in ("bottom", "pedal_right"):
                return Verdict.FAILURE
            if event.lower() in VERDICT_KEYS:
                return VERDICT_KEYS[event.lower()]


@contextmanager
def attach_pedal(controls: OperatorControls, config: PedalConfig | None
                 ) -> Iterator[FootPedal | None]:  # fmt: skip
    """The rig's foot pedal, if it has one that answers, feeding `controls` until exit.
    Absent or unreadable, it is one warning (from open_foot_pedal) and None; a `required` one
    raises instead."""
    pedal = open_foot_pedal(config, controls.press_pedal) if config is not None else None
    if pedal is None:
        yield None
        return
    with pedal:
        controls.pedal = pedal
        controls.on_prompt("foot pedal ready: left = start/stop, middle = success, "
                           "right = failure (middle and right also stop a recording)")  # fmt: skip
        try:
            yield pedal
        finally:
            controls.pedal = None
