"""`raiden task` and `raiden teacher`: the catalogue of what is demonstrated and by whom."""

from __future__ import annotations

from typing import Annotated

import typer
from sqlalchemy import func, select

from raiden_platform.cli.output import info, print_json, stdout, table, when
from raiden_platform.cli.state import CliState
from raiden_platform.db import catalog
from raiden_platform.db.engine import session_scope
from raiden_platform.db.models import Episode

task_app = typer.Typer(help="Add, list, rename, edit or remove tasks (what is demonstrated).",
                       no_args_is_help=True)  # fmt: skip
teacher_app = typer.Typer(help="Add, list, rename or remove teachers (who demonstrates).",
                          no_args_is_help=True)  # fmt: skip

JsonOption = Annotated[bool, typer.Option("--json", help="Print JSON for scripts.")]


@task_app.command("add")
def task_add(
    ctx: typer.Context,
    name: Annotated[str, typer.Argument(help="Slug: letters, digits, '_' or '-' (max 64).")],
    instruction: Annotated[
        str, typer.Option("--instruction", "-i", help="The language instruction for the task.")
    ],
) -> None:
    """Add a task."""
    state: CliState = ctx.obj
    instruction = catalog.validate_instruction(instruction)
    with session_scope(state.sessions()) as session:
        task = catalog.add_task(session, name, instruction)
        info(f"added task {task.name!r}: {task.instruction}")


@task_app.command("edit")
def task_edit(
    ctx: typer.Context,
    name: Annotated[str, typer.Argument(help="The task.")],
    instruction: Annotated[
        str, typer.Option("--instruction", "-i", help="The new language instruction.")
    ],
) -> None:
    """Change a task's instruction (episodes recorded before keep theirs in metadata.json)."""
    state: CliState = ctx.obj
    with session_scope(state.sessions()) as session:
        before = catalog.get_task(session, name).instruction
        task = catalog.set_instruction(session, name, instruction)
        info(f"task {task.name!r}: instruction {before!r} -> {task.instruction!r}")


@task_app.command("rename")
def task_rename(
    ctx: typer.Context,
    old: Annotated[str, typer.Argument(help="The task's name.")],
    new: Annotated[str, typer.Argument(help="Its new name.")],
) -> None:
    """Rename a task that has no episodes."""
    _rename(ctx, "task", old, new)


@task_app.command("remove")
def task_remove(ctx: typer.Context,
                name: Annotated[str, typer.Argument(help="The task.")]) -> None:  # fmt: skip
    """Remove a task that has no episodes."""
    _remove(ctx, "task", name)


def _rename(ctx: typer.Context, kind: str, old: str, new: str) -> None:
    state: CliState = ctx.obj
    with session_scope(state.sessions()) as session:
        catalog.rename(session, kind, old, new)
        info(f"renamed {kind} {old!r} to {new!r}")


def _remove(ctx: typer.Context, kind: str, name: str) -> None:
    state: CliState = ctx.obj
    with session_scope(state.sessions()) as session:
        catalog.remove(session, kind, name)
        info(f"removed {kind} {name!r}")


@task_app.command("list")
def task_list(ctx: typer.Context, as_json: JsonOption = False) -> None:
    """List tasks with their episode counts."""
    state: CliState = ctx.obj
    with session_scope(state.sessions()) as session:
        counts = dict(
            session.execute(select(Episode.task_id, func.count()).group_by(Episode.task_id)).all()
        )
        tasks = catalog.list_tasks(session)
    if as_json:
        print_json(
            [
                {
                    "name": t.name,
                    "instruction": t.instruction,
                    "episodes": counts.get(t.id, 0),
                    "created_at": t.created_at.isoformat(),
                }
                for t in tasks
            ]
        )
        return
    if not tasks:
        info("no tasks yet: add one with `raiden task add NAME --instruction TEXT`")
        return
    stdout.print(
        table(
            "Tasks",
            ["name", "instruction", "episodes", "created (UTC)"],
            [(t.name, t.instruction, counts.get(t.id, 0), when(t.created_at)) for t in tasks],
        )
    )


@teacher_app.command("add")
def teacher_add(
    ctx: typer.Context,
    name: Annotated[str, typer.Argument(help="The teacher's name (max 64 characters).")],
) -> None:
    """Add a teacher."""
    state: CliState = ctx.obj
    with session_scope(state.sessions()) as session:
        teacher = catalog.add_teacher(session, name)
        info(f"added teacher {teacher.name!r}")


@teacher_app.command("rename")
def teacher_rename(
    ctx: typer.Context,
    old: Annotated[str, typer.Argument(help="The teacher's name.")],
    new: Annotated[str, typer.Argument(help="Their new name.")],
) -> None:
    """Rename a teacher who has no episodes."""
    _rename(ctx, "teacher", old, new)


@teacher_app.command("remove")
def teacher_remove(ctx: typer.Context,
                   name: Annotated[str, typer.Argument(help="The teacher.")]) -> None:  # fmt: skip
    """Remove a teacher who has no episodes."""
    _remove(ctx, "teacher", name)


@teacher_app.command("list")
def teacher_list(ctx: typer.Context, as_json: JsonOption = False) -> None:
    """List teachers with their episode counts."""
    state: CliState = ctx.obj
    with session_scope(state.sessions()) as session:
        counts = dict(
            session.execute(
                select(Episode.teacher_id, func.count()).group_by(Episode.teacher_id)
            ).all()
        )
        teachers = catalog.list_teachers(session)
    if as_json:
        print_json(
            [
                {
                    "name": t.name,
                    "episodes": counts.get(t.id, 0),
                    "created_at": t.created_at.isoformat(),
                }
                for t in teachers
            ]
        )
        return
    if not teachers:
        info("no teachers yet: add one with `raiden teacher add NAME`")
        return
    stdout.print(
        table(
            "Teachers",
            ["name", "episodes", "created (UTC)"],
            [(t.name, counts.get(t.id, 0), when(t.created_at)) for t in teachers],
        )
    )
