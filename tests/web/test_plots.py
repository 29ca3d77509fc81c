"""SVG plots: the points are the coordinates in tenths of a pixel, whatever the data."""

from __future__ import annotations

import numpy as np

from raiden_platform.web import plots


def test_points_are_the_rounded_tenths_of_the_finite_samples() -> None:
    rng = np.random.default_rng(4)
    xs = np.sort(rng.uniform(plots.LEFT, plots.WIDTH - plots.RIGHT, 900))
    ys = rng.uniform(plots.TOP, plots.HEIGHT - plots.BOTTOM, 900)
    ys[[0, 17, 899]] = [np.nan, np.inf, np.nan]
    finite = np.isfinite(ys)
    expected = np.rint(np.column_stack([xs[finite], ys[finite]]) * 10).astype(np.int64)
    assert plots._points(xs, ys) == " ".join(str(v) for v in expected.ravel())


def test_a_900_frame_episode_draws_14_joint_panels() -> None:
    grid = np.arange(900, dtype=np.int64) * 33_333_333
    joints = np.sin(np.linspace(0, 6, 900)[:, None] + np.arange(14))
    panels = plots.joint_panels(grid, joints, joints + 0.01)
    assert len(panels) == 14
    for svg in panels:
        assert svg.count("<polyline") == 2
        numbers = [int(v) for line in svg.split('points="')[1:] for v in line.split('"')[0].split()]
        assert len(numbers) == 2 * 2 * 900
        assert min(numbers) >= 0 and max(numbers) <= 10 * plots.WIDTH
