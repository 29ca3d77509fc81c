"""A simulated person moving a leader arm: smooth, randomised, seedable joint trajectories,
a trigger that grasps and releases, and the handle's buttons on a script or on demand."""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

JOINTS = 6
#: How far from the home pose a person typically swings each joint (rad).
JOINT_AMPLITUDE_RAD = np.array([0.9, 0.7, 0.7, 0.9, 0.6, 1.2])
HOME_RAD = np.zeros(JOINTS)


@dataclass(frozen=True, slots=True)
class ButtonPress:
    button: str  # "top" or "bottom"
    at_s: float
    duration_s: float = 0.15


def _minimum_jerk(fraction: np.ndarray | float) -> tuple[np.ndarray | float, np.ndarray | float]:
    """Position and velocity shape of a minimum-jerk move over [0, 1] (velocity per unit time)."""
    s = np.clip(fraction, 0.0, 1.0)
    position = 10 * s**3 - 15 * s**4 + 6 * s**5
    velocity = 30 * s**2 - 60 * s**3 + 30 * s**4
    return position, velocity


class Demonstration:
    """Joint positions and velocities as a function of time since the start.

    Waypoints every 0.8-2.0 s within a comfortable range around home, joined by minimum-jerk
    moves, plus a faint tremor. The trigger closes and opens on its own schedule. The same
    seed gives the same demonstration.
    """

    def __init__(
        self,
        seed: int = 0,
        *,
        duration_s: float = 3600.0,
        home_rad: np.ndarray | None = None,
        buttons: tuple[ButtonPress, ...] = (),
    ) -> None:
        rng = np.random.default_rng(seed)
        self.home = HOME_RAD if home_rad is None else np.asarray(home_rad, dtype=float)
        gaps = rng.uniform(0.8, 2.0, size=int(duration_s / 0.8) + 2)
        self._times = np.concatenate([[0.0], np.cumsum(gaps)])
        targets = rng.uniform(-1, 1, size=(len(self._times), JOINTS)) * JOINT_AMPLITUDE_RAD
        targets[0] = 0.0  # start at home
        self._targets = self.home + targets
        self._tremor_phase = rng.uniform(0, 2 * np.pi, size=JOINTS)
        grasp_gaps = rng.uniform(1.5, 4.0, size=int(duration_s / 1.5) + 2)
        self._grasp_times = np.cumsum(grasp_gaps)
        self._scripted = buttons
        self._manual: dict[str, float] = {}
        self._lock = threading.Lock()

    def joints(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(position rad, velocity rad/s) of the six joints at time `t_s`."""
        i = int(np.searchsorted(self._times, t_s, side="right")) - 1
        i = min(max(i, 0), len(self._times) - 2)
        t0, t1 = self._times[i], self._times[i + 1]
        shape, rate = _minimum_jerk((t_s - t0) / (t1 - t0))
        delta = self._targets[i + 1] - self._targets[i]
        tremor = 0.002 * np.sin(2 * np.pi * 8.0 * t_s + self._tremor_phase)
        position = self._targets[i] + delta * shape + tremor
        velocity = delta * rate / (t1 - t0) + 0.002 * 2 * np.pi * 8.0 * np.cos(
            2 * np.pi * 8.0 * t_s + self._tremor_phase
        )
        return position, velocity

    def trigger(self, t_s: float) -> float:
        """0 released .. 1 pulled: alternately grasp and release, each over ~0.4 s."""
        i = int(np.searchsorted(self._grasp_times, t_s, side="right"))
        since = t_s - (self._grasp_times[i - 1] if i > 0 else 0.0)
        pulled_after = i % 2 == 1
        ramp = float(_minimum_jerk(since / 0.4)[0])
        return ramp if pulled_after else 1.0 - ramp if i > 0 else 0.0

    def press(self, button: str, now_s: float, duration_s: float = 0.15) -> None:
        """Press a button now (keyboard, tests): it reads as held for `duration_s`."""
        with self._lock:
            self._manual[button] = now_s + duration_s

    def buttons(self, t_s: float) -> tuple[bool, bool]:
        """(top, bottom) held at time `t_s`."""
        held = {"top": False, "bottom": False}
        for press in self._scripted:
            if press.at_s <= t_s < press.at_s + press.duration_s:
                held[press.button] = True
        with self._lock:
            for button, until in self._manual.items():
                if t_s < until:
                    held[button] = True
        return held["top"], held["bottom"]
