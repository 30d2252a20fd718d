"""``rtmd identify``'s stage progress: one bar per stage, each advanced to what it reports."""
from __future__ import annotations

import types
from typing import Any

import rtmd.commands.identify as identify


class _FakeProgress:
    """Records what rich's Progress would be asked to draw."""

    made: list[_FakeProgress] = []

    def __init__(self) -> None:
        self.added: list[tuple[str, int]] = []
        self.updates: list[tuple[int, int]] = []
        _FakeProgress.made.append(self)

    def __enter__(self) -> _FakeProgress:
        return self

    def __exit__(self, *exc: Any) -> None:
        return None

    def add_task(self, name: str, total: int) -> int:
        self.added.append((name, total))
        return len(self.added) - 1

    def update(self, task: int, completed: int) -> None:
        self.updates.append((task, completed))


def test_stage_progress_makes_one_task_per_stage_and_completes_it(monkeypatch) -> None:
    monkeypatch.setattr(identify, "require_extra", lambda module, command: types.SimpleNamespace(
        Progress=_FakeProgress))
    with identify._stage_progress() as progress:
        progress("excitation", 1, 4)
        progress("excitation", 4, 4)
        progress("fit", 2, 2)
    bar = _FakeProgress.made[-1]
    assert bar.added == [("excitation", 4), ("fit", 2)]
    assert bar.updates == [(0, 1), (0, 4), (1, 2)]
