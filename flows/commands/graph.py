"""``spf2 graph``: the stage graph of a flow's setting, planned from the flow's code (flows.graph)."""

from __future__ import annotations

from pathlib import Path

import typer

from flows import DEFAULT_PRESET
from flows.commands.reproduce import DRIVES, PRESET, STORE, training_sizes
from flows.config_options import ConfigFile, Overrides, resolve

DOT = typer.Option(None, help="Also write the graph in Graphviz DOT to this file.")
PNG = typer.Option(None, help="Also draw the graph into this PNG file.")


def register(app: typer.Typer) -> None:
    @app.command("graph")
    def graph(
        preset: str | None = PRESET,
        store: str = STORE,
        flow: str = typer.Option("reproduce", help="Flow: reproduce, scaling (the data-scaling study) or retrain (a first retraining)."),
        drives: str = DRIVES,
        seeds: int | None = typer.Option(None, help="Training seeds; default: the preset's."),
        dot: Path | None = DOT,
        png: Path | None = PNG,
        config_file: ConfigFile = None,
        overrides: Overrides = None,
    ) -> None:
        """Print every stage run of the flow (run name and the runs it reads) without building or reading anything."""
        from flows.definitions import FLOWS
        from flows.graph import graph_dot, graph_png, graph_text, plan_flow
        from stages.core.errors import InputError

        if flow not in FLOWS:
            raise InputError(f"--flow: expected one of {', '.join(FLOWS)}, got {flow!r}")
        sizes = training_sizes(drives)
        name, config = resolve("reproduce", preset, config_file, overrides, {"--seeds": ("seeds", seeds)},
                               DEFAULT_PRESET)
        title = name or "config"
        nodes = plan_flow(flow, title, config, sizes, store)
        if dot is not None:
            dot.write_text(graph_dot(flow, title, nodes))
        if png is not None:
            png.write_bytes(graph_png(flow, title, nodes))
        typer.echo(graph_text(flow, title, nodes), nl=False)
