"""The shell examples of README.md and docs/*.md: each block is run by a test exactly as written
(`<!-- shell-example: NAME -->`), or says why it cannot run here (`<!-- shell-not-run: WHY -->`:
real hardware, a lab's machines, servers that run until stopped). Commands the prose quotes
inline are run where their feature is tested (the README's `prefect deployment run reprocess/…`
in tests/flows/test_cli.py)."""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
BLOCK = re.compile(
    r"(?:<!-- (shell-example|shell-not-run): (.*?) -->\n)?```(?:bash|sh)\n(.*?)```", re.S
)
RUN = {"first-steps", "query-by-hand", "review-history"}


def _blocks() -> list[tuple[str, str | None, str, str]]:
    return [(page.name, m.group(1), m.group(2) or "", m.group(3))
            for page in PAGES for m in BLOCK.finditer(page.read_text())]  # fmt: skip


def shell_example(name: str) -> str:
    found = [body for _, kind, arg, body in _blocks() if kind == "shell-example" and arg == name]
    assert len(found) == 1, f"shell example {name!r} found {len(found)} times"
    return found[0]


def test_every_shell_block_is_run_or_says_why() -> None:
    blocks = _blocks()
    assert len(blocks) > 10
    unmarked = [f"{page}: {body.splitlines()[0]}" for page, kind, _, body in blocks if kind is None]
    assert not unmarked, f"mark these shell-example or shell-not-run: {unmarked}"
    for page, kind, arg, _ in blocks:
        if kind == "shell-not-run":
            assert len(arg) > 20, f"{page}: say why the block cannot run here"
    named = {arg for _, kind, arg, _ in blocks if kind == "shell-example"}
    assert named == RUN, "a new shell example needs a test here"


def _run(block: str, cwd: Path) -> tuple[str, dict[str, int]]:
    """The block as one bash script; every failing command is reported with its status (an
    ERR trap), the script goes on, as a person typing it would."""
    trap = "trap 'echo \"@@failed $? $BASH_COMMAND\" >&2' ERR\n"
    env = {k: v for k, v in os.environ.items() if not k.startswith(("RAIDEN_", "VIRTUAL_ENV"))}
    env["PATH"] = "/usr/bin:/bin"  # `source .venv/bin/activate` is what puts raiden on it
    done = subprocess.run(["bash", "-c", trap + block], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=300)  # fmt: skip
    failed = {}
    for line in done.stderr.splitlines():
        if line.startswith("@@failed "):
            _, status, command = line.split(" ", 2)
            failed[command] = int(status)
    return done.stdout + done.stderr, failed


def test_first_steps_then_the_queries_by_hand_as_written(tmp_path: Path) -> None:
    workdir = tmp_path / "newcomer"
    workdir.mkdir()
    (workdir / ".venv").symlink_to(ROOT / ".venv")
    output, failed = _run(shell_example("first-steps"), workdir)
    # Nothing is recorded yet: labelling says so in one line (exit 2), the rest works.
    assert failed == {"raiden label pick_cube/3 failure": 2}, output
    assert "error: unknown episode 'pick_cube/3'" in output
    assert "added task 'pick_cube'" in output and "added teacher 'Ada Lovelace'" in output
    assert '"total": 0' in output and "Traceback" not in output
    assert (workdir / "data" / "raiden.db").is_file()
    for name in ("query-by-hand", "review-history"):
        output, failed = _run(shell_example(name), workdir)
        assert failed == {}, output
    assert "pick_cube" in _run(shell_example("query-by-hand"), workdir)[0]
