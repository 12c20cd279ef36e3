"""``spf2 artifacts``: list, show and trace artifacts in a store (reads only: never creates a store)."""

from __future__ import annotations

import json
from datetime import UTC
from typing import TYPE_CHECKING

import typer

from stages.core.config import DEFAULT_STORE

if TYPE_CHECKING:
    from stages.core.store import AliasEvent

StoreOption = typer.Option(DEFAULT_STORE, "--store", help="Artifact store root (any fsspec URI).")


def register(app: typer.Typer) -> None:
    artifacts = typer.Typer(help="Inspect the artifact store.", no_args_is_help=True)

    @artifacts.command("ls")
    def ls(stage: str = typer.Option(None, help="Only this stage."), store: str = StoreOption) -> None:
        """One line per artifact: stage, version, created time, files; an unreadable manifest is flagged."""
        from stages.core.store import ArtifactStore

        art_store = ArtifactStore(store)
        found, broken = art_store.ls_with_broken(stage)
        for artifact in found:
            files = ",".join(artifact.files)
            typer.echo(f"{artifact.stage:<14} {artifact.version}  {artifact.manifest.created}  {files}")
        for name, reason in broken:
            typer.echo(f"{name.split('/')[0]:<14} {name.split('/')[1]}  BROKEN: {reason}")
        aliases, broken_aliases = art_store.aliases_with_broken()
        for alias, target in aliases.items():
            typer.echo(f"alias {alias} -> {target}")
        for path, reason in broken_aliases:
            typer.echo(f"alias BROKEN: {reason}")

    @artifacts.command("show")
    def show(
        version: str,
        store: str = StoreOption,
        verify: bool = typer.Option(False, help="Check the manifest against itself, its signature (with "
                                    "SPF2_SIGNING_KEY_FILE) and the folder: re-hash files, refuse symbolic links."),
    ) -> None:
        """Print the manifest of VERSION (a version, a unique prefix or an alias)."""
        from stages.core.store import ArtifactStore

        artifact = ArtifactStore(store).get(version)
        proven = artifact.verify() if verify else None
        typer.echo(json.dumps(json.loads(artifact.manifest.model_dump_json()), indent=2))
        if proven:
            typer.echo(proven)

    @artifacts.command("lineage")
    def lineage(version: str, store: str = StoreOption) -> None:
        """The tree of inputs of VERSION, down to the raw ingest."""
        from stages.core.store import ArtifactStore

        for depth, artifact in ArtifactStore(store).lineage(version):
            typer.echo(f"{'  ' * depth}{artifact.stage}/{artifact.version}")

    @artifacts.command("alias")
    def alias(
        name: str,
        version: str | None = typer.Argument(None, help="Version (or prefix, stage/version, alias) to point NAME at."),
        history: bool = typer.Option(False, "--history", help="Show NAME's history instead: every move and "
                                     "every refused promotion, oldest first."),
        store: str = StoreOption,
    ) -> None:
        """Point alias NAME (e.g. production-tiny) at VERSION, or show its history (--history)."""
        from stages.core.errors import InputError
        from stages.core.store import ArtifactStore

        if history == (version is not None):
            raise InputError("artifacts alias: give either VERSION (point NAME at it) or --history (show it)")
        art_store = ArtifactStore(store)
        if history:
            events = art_store.alias_history(name)
            for event in events:
                typer.echo(history_line(event))
            if not events:
                typer.echo(f"alias {name}: no history in {store}")
            return
        artifact = art_store.set_alias(name, version)
        typer.echo(f"{name} -> {artifact.stage}/{artifact.version}")

    app.add_typer(artifacts, name="artifacts")


def history_line(event: AliasEvent) -> str:
    """One event of an alias's history: time (UTC), moved or kept, the artifact, preset, metrics, reason."""
    metrics = " ".join(f"{k}={'-' if v is None else f'{v:.6g}'}" for k, v in event.metrics.items())
    fields = [event.time.astimezone(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"), "moved" if event.moved else "kept ",
              f"{event.stage}/{event.version}", f"preset={event.preset or '-'}", metrics, event.reason]
    return "  ".join(field for field in fields if field)
