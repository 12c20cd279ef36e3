"""`spf2 export forecasts|detections|tracks` and `spf2 import detections`: exchange with the field's tools
(KITTI velodyne scans and object / tracking labels, nuScenes results JSON)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from stages.core.config import DEFAULT_MAX_RANGE_M, DEFAULT_STORE
from stages.core.errors import InputError

if TYPE_CHECKING:
    from stages.exchange.nuscenes import ExportCounts

Store = Annotated[str, typer.Option(help="Artifact store root (any fsspec URI).")]
Calib = Annotated[Path | None, typer.Option(
    help="KITTI calib (object, tracking or raw) giving the camera frame; default the nominal KITTI axes, no P2.")]
NuScenesRoot = Annotated[Path | None, typer.Option(
    help="With --format nuscenes: the nuScenes dataroot the dataset was ingested from (its sample tokens).")]
NuScenesVersion = Annotated[str | None, typer.Option(
    help="With --format nuscenes: the table folder (e.g. v1.0-mini); default the only one under the dataroot.")]


def _check_format(chosen: str, known: tuple[str, ...]) -> None:
    """InputError unless ``chosen`` is one of ``known``."""
    if chosen not in known:
        raise InputError(f"--format must be one of {', '.join(known)}, got {chosen!r}")


def _write_nuscenes(out: Path, submission: dict, counts: ExportCounts, store: str) -> None:
    """Write a nuScenes submission to the file ``out`` atomically and report what it holds."""
    from flows.detect_folder import _write_bytes, check_out_folder
    from stages.core.store import ArtifactStore

    if out.is_dir():
        raise InputError(f"{out}: --out is a folder; give the JSON file to write")
    check_out_folder(out.absolute().parent, ArtifactStore(store))
    out.absolute().parent.mkdir(parents=True, exist_ok=True)
    _write_bytes(out, json.dumps(submission).encode())
    left = ", ".join(f"{n} {c}" for c, n in sorted(counts.unknown_class.items()))
    typer.echo(f"{counts.boxes} boxes in {counts.samples} samples; left out: {counts.not_keyframe} not on a keyframe, "
               f"{counts.over_limit} over the per-sample limit, no nuScenes class: {left or 'none'}")
    typer.echo(str(out))


def _nuscenes_root(root: Path | None) -> Path:
    """The --nuscenes-root a nuScenes export needs."""
    if root is None:
        raise InputError("--format nuscenes needs --nuscenes-root DIR (the dataset keeps no sample tokens)")
    return root


def register(app: typer.Typer) -> None:
    """Add the ``export`` and ``import`` command groups to ``app``."""
    export_app = typer.Typer(help="Write artifacts in other tools' formats (KITTI, nuScenes).", no_args_is_help=True)
    import_app = typer.Typer(help="Read other tools' results into artifacts.", no_args_is_help=True)

    @export_app.command("forecasts")
    def export_forecasts(
        version: Annotated[str, typer.Argument(help="Forecasts artifact (or a dataset: its real scans).")],
        out: Annotated[Path, typer.Option(help="New folder: velodyne/NNNNNN.bin, manifest.json, calib.txt.")],
        format: Annotated[str, typer.Option("--format", help="kitti")] = "kitti",
        calib: Calib = None,
        store: Store = DEFAULT_STORE,
    ) -> None:
        """Every forecast scan as a KITTI velodyne .bin (float32 x y z intensity, intensity 0) and a manifest
        naming its sequence, origin frame and step."""
        from flows.kitti_exchange import export_scans
        from stages.core.store import ArtifactStore

        _check_format(format, ("kitti",))
        manifest = export_scans(ArtifactStore(store), version, out, calib)
        typer.echo(f"wrote {len(manifest.scans)} scans of {manifest.stage} {manifest.artifact}")
        typer.echo(str(out))

    @export_app.command("detections")
    def export_detections(
        version: Annotated[str, typer.Argument(help="Detections artifact.")],
        out: Annotated[Path, typer.Option(help="kitti: a new folder; nuscenes: the JSON file.")],
        format: Annotated[str, typer.Option("--format", help="kitti or nuscenes")] = "kitti",
        calib: Calib = None,
        step: Annotated[int | None, typer.Option(help="nuscenes, forecast detections: the forecast step k.")] = None,
        nuscenes_root: NuScenesRoot = None,
        nuscenes_version: NuScenesVersion = None,
        store: Store = DEFAULT_STORE,
    ) -> None:
        """KITTI object labels, one file per scan (label_2/NNNNNN.txt, the names `export forecasts` gives),
        or a nuScenes detection submission (global frame)."""
        from stages.core.store import ArtifactStore

        _check_format(format, ("kitti", "nuscenes"))
        if format == "nuscenes":
            from stages.exchange.nuscenes import detection_results

            _write_nuscenes(out, *detection_results(ArtifactStore(store), version, _nuscenes_root(nuscenes_root),
                                                    nuscenes_version, step), store)
            return
        from flows.kitti_exchange import export_detections as write_labels

        manifest = write_labels(ArtifactStore(store), version, out, calib)
        typer.echo(f"wrote {len(manifest.scans)} label files")
        typer.echo(str(out))

    @export_app.command("tracks")
    def export_tracks(
        version: Annotated[str, typer.Argument(help="Track artifact (its whole-sequence tracks).")],
        out: Annotated[Path, typer.Option(help="kitti: a new folder; nuscenes: the JSON file.")],
        format: Annotated[str, typer.Option("--format", help="kitti or nuscenes")] = "kitti",
        calib: Calib = None,
        nuscenes_root: NuScenesRoot = None,
        nuscenes_version: NuScenesVersion = None,
        store: Store = DEFAULT_STORE,
    ) -> None:
        """KITTI tracking results, one <sequence>.txt per sequence (calib/<sequence>.txt beside), or a
        nuScenes tracking submission (global frame)."""
        from stages.core.store import ArtifactStore

        _check_format(format, ("kitti", "nuscenes"))
        if format == "nuscenes":
            from stages.exchange.nuscenes import tracking_results

            _write_nuscenes(out, *tracking_results(ArtifactStore(store), version, _nuscenes_root(nuscenes_root),
                                                   nuscenes_version), store)
            return
        from flows.kitti_exchange import export_tracks as write_tracks

        sequences = write_tracks(ArtifactStore(store), version, out, calib)
        typer.echo(f"wrote {len(sequences)} sequences")
        typer.echo(str(out))

    @import_app.command("detections")
    def import_detections(
        labels: Annotated[Path, typer.Argument(help="Folder of label files NNNNNN.txt, one per exported scan.")],
        export: Annotated[Path, typer.Option(help="The folder `spf2 export forecasts` wrote (manifest, calib).")],
        format: Annotated[str, typer.Option("--format", help="kitti-object (16 columns, score last)")] = "kitti-object",
        detector: Annotated[str, typer.Option(help="Report name of the detector that wrote the labels.")] = "external",
        max_range: Annotated[float, typer.Option(help="Refuse a box centred or sized beyond this (m).")] = DEFAULT_MAX_RANGE_M,
        store: Store = DEFAULT_STORE,
    ) -> None:
        """An external detector's KITTI object labels on exported scans -> a detections artifact of those scans
        (what `spf2 detect --artifact` writes). Last line: its version."""
        from flows.kitti_exchange import import_detections as read_labels
        from schemas.meta import DetectionsMeta
        from stages.core.store import ArtifactStore

        _check_format(format, ("kitti-object",))
        art = read_labels(ArtifactStore(store), labels, export, detector, max_range)
        meta = art.read_meta(DetectionsMeta)
        typer.echo(f"{meta.rows} boxes of {meta.detector} on the {meta.scans} scans of {meta.forecasts or meta.dataset}")
        typer.echo(art.version)

    app.add_typer(export_app, name="export")
    app.add_typer(import_app, name="import")
