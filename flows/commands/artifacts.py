"""``spf2 artifacts``: list, show and trace artifacts in a store."""

from __future__ import annotations

import json

import typer

from stages.core.store import ArtifactStore

StoreOption = typer.Option("data/", "--store", help="Artifact store root (any fsspec URI).")


def register(app: typer.Typer) -> None:
    artifacts = typer.Typer(help="Inspect the artifact store.", no_args_is_help=True)

    @artifacts.command("ls")
    def ls(stage: str = typer.Option(None, help="Only this stage."), store: str = StoreOption) -> None:
        """One line per artifact: stage, version, created time, files."""
        art_store = ArtifactStore(store)
        for artifact in art_store.ls(stage):
            files = ",".join(artifact.files)
            typer.echo(f"{artifact.stage:<14} {artifact.version}  {artifact.manifest.created}  {files}")
        for alias, target in art_store.aliases().items():
            typer.echo(f"alias {alias} -> {target}")

    @artifacts.command("show")
    def show(version: str, store: str = StoreOption, verify: bool = typer.Option(False, help="Re-hash files.")) -> None:
        """Print the manifest of VERSION (a version, a unique prefix or an alias)."""
        artifact = ArtifactStore(store).get(version)
        if verify:
            artifact.verify()
        typer.echo(json.dumps(json.loads(artifact.manifest.model_dump_json()), indent=2))

    @artifacts.command("lineage")
    def lineage(version: str, store: str = StoreOption) -> None:
        """The tree of inputs of VERSION, down to the raw ingest."""
        for depth, artifact in ArtifactStore(store).lineage(version):
            typer.echo(f"{'  ' * depth}{artifact.stage}/{artifact.version}")

    @artifacts.command("alias")
    def alias(name: str, version: str, store: str = StoreOption) -> None:
        """Point alias NAME (e.g. production) at VERSION."""
        artifact = ArtifactStore(store).set_alias(name, version)
        typer.echo(f"{name} -> {artifact.stage}/{artifact.version}")

    app.add_typer(artifacts, name="artifacts")
