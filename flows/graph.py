"""The stage graph of a flow, planned from the flow's own code: what ``spf2 graph`` prints and draws.

A flow is plain Python over one ``call(task, *args)`` per stage run (``flows.reproduce.run_pipeline`` is the
whole reproduce pipeline in one function, ``flows.scaling.scaling_pipeline`` the data-scaling study). Three
adapters run that same code: a Prefect task run per call (``spf2 reproduce``), the plain stage body under
``cache_only`` (the cached rerun, flows.tasks.cached_result) and :class:`Planner` here, which builds and reads
nothing: each call becomes a :class:`Node` (its stage and the run name Prefect gives it), its result a
:class:`flows.tasks.Planned` placeholder, and every placeholder among a later call's arguments an edge.

A choice made on data is planned as its task says (``RunOptions.planned``): the SPFNet candidates are ranked
by validation CD at run time (``rank``), and the plan keeps them in their declared order, so the first
candidate leads and later seeds train it.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, TypeVar

from flows import DEFAULT_REPORTS
from flows.definitions import DEFAULT_DRIVES, definition_of
from flows.reproduce import ReproduceConfig, resolve_setting
from flows.tasks import RUN_OPTIONS, Planned, stage_of
from stages.core.config import DEFAULT_STORE

T = TypeVar("T")

"""The flows that can be planned. A retraining is planned as the first one (no production pipeline yet: which
pipeline the alias points at is the store's)."""


@dataclass(frozen=True)
class Node:
    """One stage run of a flow: its position in call order (from 1), stage, run label and the runs it reads."""

    index: int
    stage: str
    label: str
    inputs: tuple[int, ...]

    @property
    def name(self) -> str:
        """The Prefect task run name of the call: ``<stage>[label]``."""
        return f"{self.stage}[{self.label}]"


def found_in(value: Any, kind: type[T]) -> Iterator[T]:
    """Every instance of ``kind`` in ``value`` (a call argument or result: a version, or lists, tuples and dicts
    of them; a parameter model holds none)."""
    if isinstance(value, kind):
        yield value
    elif isinstance(value, list | tuple):
        for item in value:
            yield from found_in(item, kind)
    elif isinstance(value, dict):
        for item in value.values():
            yield from found_in(item, kind)


class Planner:
    """A flow's ``call(task, *args)`` that records each call as a node and returns its planned result.

    A call made again with the same arguments (each seed's run asks for the same dataset) is the same stage run
    (the store's cache hit): it returns the first call's result and adds no node."""

    def __init__(self) -> None:
        self.nodes: list[Node] = []
        self.made: dict[tuple[Callable[..., Any], str], Any] = {}

    def __call__(self, task: Callable[..., Any], *args: Any) -> Any:
        bound = inspect.signature(task).bind(*args)
        bound.apply_defaults()
        key = (task, repr(bound.arguments))
        if key not in self.made:
            options = RUN_OPTIONS[task]
            inputs = tuple(sorted({p.node for p in found_in(list(bound.arguments.values()), Planned)}))
            node = Node(len(self.nodes) + 1, stage_of(task), options.label(bound.arguments), inputs)
            self.nodes.append(node)
            self.made[key] = options.planned(bound.arguments, Planned(node.index))
        return self.made[key]


def plan_flow(flow: str, preset: str, config: ReproduceConfig, drives: tuple[int, ...] = DEFAULT_DRIVES,
              store: str = DEFAULT_STORE) -> list[Node]:
    """The stage runs of ``flow`` (``reproduce``, ``scaling`` over the training-set sizes ``drives``, or
    ``retrain``, planned as a first retraining) of the setting ``config`` named ``preset``, in call order; no
    artifact is read from ``store``, nothing is built (the count of simulated drives in its raw folder is
    looked up)."""
    definition = definition_of(flow)
    planner = Planner()
    run = resolve_setting(preset, config, store, None, DEFAULT_REPORTS, definition.suffix, builds=False)
    definition.pipeline(run, 1, None, planner, **({"drives": drives} if "drives" in definition.options else {}))
    return planner.nodes


def depths(nodes: list[Node]) -> dict[int, int]:
    """Each node's layer: 0 for a node that reads no other run, else one more than its deepest input."""
    layer: dict[int, int] = {}
    for node in nodes:  # call order is a topological order: an input was returned before it was passed
        layer[node.index] = 1 + max((layer[i] for i in node.inputs), default=-1)
    return layer


def graph_text(flow: str, preset: str, nodes: list[Node]) -> str:
    """The plan as text: a header, then one line per stage run (index, run name, the runs it reads)."""
    counts: dict[str, int] = {}
    for node in nodes:
        counts[node.stage] = counts.get(node.stage, 0) + 1
    width = max(len(node.name) for node in nodes)
    header = (f"spf2 {flow} --preset {preset}: {len(nodes)} stage runs in call order, "
              f"{max(depths(nodes).values()) + 1} layers deep; `<-` the runs whose artifacts a run reads. SPFNet "
              "candidates are ranked on validation CD when the flow runs: the plan lets the first declared one lead.")
    lines = [header, "stages: " + ", ".join(f"{stage} x{n}" for stage, n in counts.items()), ""]
    for node in nodes:
        reads = "  <- " + ", ".join(f"#{i}" for i in node.inputs) if node.inputs else ""
        lines.append(f"#{node.index:<4} {node.name:<{width}}{reads}".rstrip())
    return "\n".join(lines) + "\n"


def graph_dot(flow: str, preset: str, nodes: list[Node]) -> str:
    """The plan in Graphviz DOT (``dot -Tsvg``): one box per stage run, labelled with its run name."""
    lines = [f'digraph "spf2-{flow}-{preset}" {{', "  rankdir=LR;", '  node [shape=box, fontsize=9];']
    for node in nodes:
        label = node.name.replace('"', "'")
        lines.append(f'  n{node.index} [label="#{node.index} {label}"];')
    lines += [f"  n{i} -> n{node.index};" for node in nodes for i in node.inputs]
    return "\n".join([*lines, "}"]) + "\n"


def graph_png(flow: str, preset: str, nodes: list[Node]) -> bytes:
    """PNG of the plan: one column per layer (left to right), a box per stage run named by its stage and
    coloured by it, a line per artifact read."""
    from stages.core.plots import png_bytes, pyplot

    plt = pyplot()
    layer = depths(nodes)
    columns: dict[int, list[Node]] = {}
    for node in nodes:
        columns.setdefault(layer[node.index], []).append(node)
    tallest = max(len(column) for column in columns.values())
    place = {node.index: (x, tallest - 1 - row - (tallest - len(column)) / 2)
             for x, column in columns.items() for row, node in enumerate(column)}
    stages = list(dict.fromkeys(node.stage for node in nodes))
    colours = {stage: plt.get_cmap("tab20")(i % 20) for i, stage in enumerate(stages)}
    fig, ax = plt.subplots(figsize=(2.2 + 1.9 * len(columns), 1.0 + 0.28 * tallest))
    for node in nodes:
        x, y = place[node.index]
        for i in node.inputs:
            ax.plot([place[i][0] + 0.4, x - 0.4], [place[i][1], y], color="0.75", linewidth=0.5, zorder=1)
    for node in nodes:
        x, y = place[node.index]
        ax.text(x, y, f"{node.stage} #{node.index}", ha="center", va="center", fontsize=6, zorder=2,
                bbox={"boxstyle": "round,pad=0.25", "facecolor": colours[node.stage], "edgecolor": "0.4",
                      "linewidth": 0.4})
    ax.set_xlim(-0.6, len(columns) - 0.4)
    ax.set_ylim(-1.0, tallest)
    ax.axis("off")
    ax.set_title(f"spf2 {flow} --preset {preset}: {len(nodes)} stage runs, read left to right", fontsize=9)
    return png_bytes(fig, dpi=110)
