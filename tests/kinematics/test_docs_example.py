"""The kinematics page's example runs as written."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import numpy as np

PAGE = Path(__file__).resolve().parents[2] / "docs" / "kinematics.md"


def test_the_kinematics_example_runs() -> None:
    found = re.findall(r"<!-- readme-example: kinematics -->\n```python\n(.*?)```",
                       PAGE.read_text(), re.DOTALL)  # fmt: skip
    assert len(found) == 1
    output = io.StringIO()
    with contextlib.redirect_stdout(output):
        exec(compile(found[0], str(PAGE), "exec"), {})
    numbers = [float(x) for x in re.findall(r"-?\d+\.\d*", output.getvalue())]
    assert len(numbers) == 3 and np.linalg.norm(numbers) > 0.2  # a real reach, not zeros
    assert "(6, 2)" in output.getvalue()
