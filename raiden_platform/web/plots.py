"""Server-rendered SVG plots: joints and grippers over time (measured against commanded) and
each camera's sync error. Plain strings built with numpy, no plotting library; every text that
came from a recording is escaped."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from markupsafe import Markup, escape

WIDTH, HEIGHT = 320, 96
LEFT, RIGHT, TOP, BOTTOM = 44, 6, 14, 16
ARM_NAMES = ("joint 1", "joint 2", "joint 3", "joint 4", "joint 5", "joint 6", "gripper")


def joint_names(columns: int) -> list[str]:
    """Series names for `joints` columns: [left arm 6, left gripper, right arm 6, right gripper]
    on a bimanual rig, one arm's 7 otherwise."""
    if columns == 14:
        return [f"{side} {name}" for side in ("left", "right") for name in ARM_NAMES]
    if columns == 7:
        return list(ARM_NAMES)
    return [f"column {i}" for i in range(columns)]


@dataclass(frozen=True, slots=True)
class Panel:
    """One small plot: a title, the x values (seconds) and one or two series."""

    title: str
    unit: str
    times_s: npt.NDArray[np.float64]
    series: Sequence[npt.NDArray[np.float64]]  # drawn in the order given
    styles: Sequence[str]  # css classes: "measured", "commanded", "sync"


#: "0" .. "3200": every coordinate a plot can have, in tenths of a pixel, as text.
_NUMBERS = np.array([str(i) for i in range(10 * max(WIDTH, HEIGHT) + 1)], dtype=object)


def _points(xs: npt.NDArray[np.float64], ys: npt.NDArray[np.float64]) -> str:
    """`x y x y ...` in tenths of a pixel as integers (the polyline is drawn at scale 0.1):
    finer than the screen. The text of each integer is looked up, not formatted: turning
    numbers into text was most of a plot's cost (str() of 25,000 integers for 14 plots)."""
    finite = np.isfinite(ys)
    tenths = np.rint(np.column_stack([xs[finite], ys[finite]]) * 10).astype(np.intp)
    np.clip(tenths, 0, len(_NUMBERS) - 1, out=tenths)  # inside the viewBox already
    return " ".join(_NUMBERS[tenths.ravel()].tolist())


def _fmt(value: float) -> str:
    return f"{value:.3g}"


def panel_svg(panel: Panel, frames: int) -> Markup:
    """One panel as an inline SVG. `data-frames` lets the page's script place the frame cursor
    (x of frame i = LEFT + i / (frames - 1) * plot width)."""
    plot_w, plot_h = WIDTH - LEFT - RIGHT, HEIGHT - TOP - BOTTOM
    times = panel.times_s
    span = float(times[-1] - times[0]) if len(times) > 1 else 1.0
    span = span or 1.0
    values = np.concatenate([s[np.isfinite(s)] for s in panel.series] or [np.zeros(1)])
    low, high = (float(values.min()), float(values.max())) if values.size else (0.0, 1.0)
    if high - low < 1e-9:
        low, high = low - 0.5, high + 0.5
    xs = LEFT + (times - times[0]) / span * plot_w
    lines = []
    for series, style in zip(panel.series, panel.styles, strict=True):
        ys = TOP + (high - series) / (high - low) * plot_h
        lines.append(
            f'<polyline class="{style}" transform="scale(0.1)" '
            f'vector-effect="non-scaling-stroke" points="{_points(xs, ys)}"/>'
        )
    title = escape(panel.title)
    unit = escape(panel.unit)
    return Markup(
        f'<svg class="plot" viewBox="0 0 {WIDTH} {HEIGHT}" width="{WIDTH}" height="{HEIGHT}" '
        f'role="img" aria-label="{title}" data-frames="{frames}" data-left="{LEFT}" '
        f'data-width="{plot_w}">'
        f'<rect class="frame" x="{LEFT}" y="{TOP}" width="{plot_w}" height="{plot_h}"/>'
        f'<text x="{LEFT}" y="10" class="title">{title} ({unit})</text>'
        f'<text x="{LEFT - 3}" y="{TOP + 8}" class="tick" text-anchor="end">{_fmt(high)}</text>'
        f'<text x="{LEFT - 3}" y="{TOP + plot_h}" class="tick" text-anchor="end">'
        f"{_fmt(low)}</text>"
        f'<text x="{LEFT}" y="{HEIGHT - 3}" class="tick">0 s</text>'
        f'<text x="{WIDTH - RIGHT}" y="{HEIGHT - 3}" class="tick" text-anchor="end">'
        f"{_fmt(span)} s</text>"
        + "".join(lines)
        + f'<line class="cursor" x1="{LEFT}" x2="{LEFT}" y1="{TOP}" y2="{TOP + plot_h}"/>'
        "</svg>"
    )


def joint_panels(
    times_ns: npt.NDArray[np.int64],
    measured: npt.NDArray[np.floating],
    commanded: npt.NDArray[np.floating] | None,
) -> list[Markup]:
    """One panel per joint column: measured (solid) and commanded (dashed) on the same axis."""
    times_s = (times_ns - times_ns[0]).astype(np.float64) / 1e9
    frames = len(times_ns)
    panels = []
    for column, name in enumerate(joint_names(measured.shape[1])):
        series = [measured[:, column].astype(np.float64)]
        styles = ["measured"]
        if commanded is not None and commanded.shape == measured.shape:
            series.append(commanded[:, column].astype(np.float64))
            styles.append("commanded")
        unit = "0 closed .. 1 open" if "gripper" in name else "rad"
        panels.append(panel_svg(Panel(name, unit, times_s, series, styles), frames))
    return panels


def sync_panel(camera: str, times_ns: npt.NDArray[np.int64],
               error_ns: npt.NDArray[np.int64]) -> Markup:  # fmt: skip
    times_s = (times_ns - times_ns[0]).astype(np.float64) / 1e9
    error_ms = error_ns.astype(np.float64) / 1e6
    return panel_svg(Panel(f"{camera} sync error", "ms", times_s, [error_ms], ["sync"]),
                     len(times_ns))  # fmt: skip
