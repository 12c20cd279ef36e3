"""The stage runs a flow runs, traced from its cached rerun: what the plans of flows.graph are checked against."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from flows.graph import found_in
from flows.tasks import cached_result, stage_of


def traced(pipeline: Callable[[Callable[..., Any]], object]) -> list[tuple[str, tuple[int, ...]]]:
    """(stage, the earlier stage runs whose results it was given) of each distinct stage run of
    ``pipeline(call)`` in call order, recorded from its cached rerun (every stage must be a cache hit). A call
    made again with the same arguments is the same stage run."""
    runs: list[tuple[str, tuple[int, ...]]] = []
    made_by: dict[str, int] = {}
    seen: dict[tuple[Callable[..., Any], str], Any] = {}

    def record(call: Callable[..., Any]) -> Callable[..., Any]:
        def recorded(task: Callable[..., Any], *args: Any) -> Any:
            key = (task, repr(args))
            if key in seen:
                return seen[key]
            result = seen[key] = call(task, *args)
            inputs = tuple(sorted({made_by[v] for v in found_in(list(args), str) if v in made_by}))
            runs.append((stage_of(task), inputs))
            for version in found_in(result, str):
                made_by.setdefault(version, len(runs))
            return result
        return recorded

    assert cached_result(lambda call: pipeline(record(call))) is not None, "not every stage run is cached"
    return runs
