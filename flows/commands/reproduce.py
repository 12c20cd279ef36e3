"""``spf2 reproduce``: the whole pipeline of one preset, end to end, under Prefect."""

from __future__ import annotations

import json
import os

import typer

from flows import DEFAULT_PRESET, DEFAULT_REPORTS, PRESET_NAMES
from flows.config_options import ConfigFile, Overrides, resolve
from stages.core.config import DEFAULT_STORE

PRESET = typer.Option(None, help=f"End-to-end setting: {', '.join(PRESET_NAMES)} (flows.reproduce.PRESETS; "
                                 f"default {DEFAULT_PRESET}, or the --config file's).")
STORE = typer.Option(DEFAULT_STORE, help="Artifact store root (any fsspec URI).")
RAW_DIR = typer.Option(None, help="Drives to use as they are (--source's format); default: simulate KITTI raw drives "
                                  "into <store>/_raw/<preset>.")
SOURCE = typer.Option(None, help="Raw format of --raw-dir: kitti-raw (default) or nuscenes; kitti-odometry and "
                                 "folder carry no boxes and are refused (use spf2 ingest / train / forecast).")
OUT = typer.Option(DEFAULT_REPORTS, help="Folder for the human-readable reports.")
NPROC = typer.Option(1, help="Training processes (torchrun).")
DASK_ADDRESS = typer.Option(None, help="Dask scheduler address; default: a LocalCluster.")
DRIVES = typer.Option("2,3", help="Comma-separated training-set sizes (drives) of the scaling study.")


def training_sizes(drives: str) -> tuple[int, ...]:
    """The training-set sizes of ``--drives`` (``2,3``); InputError naming the option otherwise."""
    from stages.core.errors import InputError

    try:
        return tuple(int(n) for n in drives.split(","))
    except ValueError:
        raise InputError(f"--drives: expected comma-separated drive counts such as 2,3, got {drives!r}") from None


def register(app: typer.Typer) -> None:
    @app.command("reproduce")
    def reproduce(
        preset: str | None = PRESET,
        store: str = STORE,
        raw_dir: str = RAW_DIR,
        source: str | None = SOURCE,
        out: str = OUT,
        nproc: int = NPROC,
        dask_address: str = DASK_ADDRESS,
        seeds: int | None = typer.Option(
            None, help="Training seeds (each seeded stage run once per seed; front page as mean ± std); "
                       "default: the preset's."),
        config_file: ConfigFile = None,
        overrides: Overrides = None,
    ) -> None:
        """Simulate, ingest, train, forecast, run baselines and evaluate; prints the report folder last."""
        from flows.definitions import run_or_reuse

        name, config = resolve("reproduce", preset, config_file, overrides, {"--seeds": ("seeds", seeds), "--source": ("source", source)},
                               DEFAULT_PRESET)
        summary = run_or_reuse(
            "reproduce", preset=name, config=config, store=store, raw_dir=raw_dir, out_dir=out, nproc=nproc,
            dask_address=dask_address,
        )
        typer.echo(json.dumps(summary, indent=2))
        typer.echo(summary["report_dir"])

    @app.command("scaling")
    def scaling(
        preset: str | None = PRESET,
        drives: str = DRIVES,
        seeds: int | None = typer.Option(
            None, help="Training seeds per size (seed, seed + 1, ...; mean ± std over them); default: the preset's."),
        labelled_drives: int | None = typer.Option(
            None, help="Labelled training drives (the first ones, in every training set): the detector learns "
                       "from them; default: the smallest size."),
        store: str = STORE,
        raw_dir: str = RAW_DIR,
        source: str | None = SOURCE,
        out: str = OUT,
        nproc: int = NPROC,
        dask_address: str = DASK_ADDRESS,
        config_file: ConfigFile = None,
        overrides: Overrides = None,
    ) -> None:
        """Data-scaling study: CD, EMD and SPF2's AADE / AFDE on fixed test drives vs. training drives, K seeds
        per size; prints the table, then the report folder last. All cached: no Prefect, no Dask."""
        from flows.definitions import run_or_reuse
        from stages.evaluate.scaling_report import FRONT_PAGE

        sizes = training_sizes(drives)
        name, config = resolve("reproduce", preset, config_file, overrides, {"--source": ("source", source)},
                               DEFAULT_PRESET)
        study = run_or_reuse("scaling", preset=name, drives=sizes, config=config, store=store, raw_dir=raw_dir, out_dir=out,
                             nproc=nproc, dask_address=dask_address, seeds=seeds, labelled_drives=labelled_drives)
        with open(os.path.join(str(study["report_dir"]), FRONT_PAGE)) as page:
            typer.echo(page.read())
        typer.echo(study["report_dir"])

    @app.command("retrain")
    def retrain(
        preset: str | None = PRESET,
        store: str = STORE,
        raw_dir: str = RAW_DIR,
        source: str | None = SOURCE,
        add_drives: int = typer.Option(0, help="Simulate this many new drives first (simulated data only)."),
        alias: str = typer.Option(None, help="Alias moved to the new pipeline when the promotion rule says so; "
                                             "default: production-<preset>."),
        labelled_drives: int | None = typer.Option(
            None, help="Labelled training drives (the first ones): the detector learns from them, later drives are "
                       "unlabeled; default: the preset's drives less its test drives."),
        out: str = OUT,
        cron: str = typer.Option(None, help="Serve the flow on this cron schedule instead of running once "
                                            "(needs a Prefect server: PREFECT_API_URL)."),
        nproc: int = NPROC,
        dask_address: str = DASK_ADDRESS,
        config_file: ConfigFile = None,
        overrides: Overrides = None,
    ) -> None:
        """Ingest new drives, retrain SPFNet, re-fine-tune the detector on its forecasts, promote the pipeline if
        the rule (held-out CD and SPF2 AADE) says so; prints the decision."""
        from flows.definitions import run_or_reuse

        name, config = resolve("reproduce", preset, config_file, overrides, {"--source": ("source", source)},
                               DEFAULT_PRESET)
        parameters = {"preset": name, "config": config, "store": store, "raw_dir": raw_dir, "add_drives": add_drives,
                      "alias": alias, "out_dir": out, "nproc": nproc, "dask_address": dask_address,
                      "labelled_drives": labelled_drives}
        if cron:
            from flows.prefect_flows import serve_retrain

            serve_retrain(parameters, cron=cron)
            return
        decision = run_or_reuse("retrain", **parameters)
        typer.echo(json.dumps(decision, indent=2))
        typer.echo(decision["production"])
