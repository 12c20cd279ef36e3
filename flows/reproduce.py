"""The end-to-end pipeline: simulate -> ingest -> split -> train SPFNet -> forecast + baselines
-> scan metrics (Table 1); detections on real and forecast scans -> tracks -> forecast-then-detect
(SPF2) and detect-then-forecast trajectories -> AADE/AFDE (Table 3), and the tracking evaluation.

Only orchestration and the named end-to-end settings live here: which stage runs on which
artifacts. The tasks (one stage entry point each) are in ``flows.tasks``, the Prefect flow that runs
the pipeline (``reproduce``) in ``flows.prefect_flows``. The stages cache by content, so a rerun with
nothing changed does no work (``flows.definitions.run_or_reuse`` then returns without importing Prefect or
starting Dask) and a run after new drives arrive redoes only what those drives change.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from typing import Annotated, Any, NamedTuple

from pydantic import AfterValidator, Field, field_validator

from flows.spf2 import DetectorSetup, Forecasters, trajectory_pipelines
from flows.tasks import (
    as_prefect_task,
    baseline_task,
    detect_task,
    evaluate_detections_task,
    evaluate_scans_task,
    evaluate_tracking_task,
    evaluate_trajectories_task,
    finetune_detector_task,
    forecast_task,
    ingest_task,
    rank_task,
    seeds_report_task,
    simulate_task,
    split_task,
    summary_report_task,
    train_detector_task,
    train_forecaster_task,
    train_task,
)
from stages.baselines.methods import LABELS, METHODS
from stages.core.config import StageParams, pick_preset
from stages.core.config_files import config_yaml
from stages.core.errors import InputError
from stages.core.threads import ThreadCounts, apply_threads
from stages.detect.config import FinetuneParams, TrainDetectorParams
from stages.detect.presets import get_preset as detector_preset
from stages.evaluate.detection_report import DetectionEvalParams
from stages.evaluate.scan_report import ScanEvalParams
from stages.evaluate.seeds_report import SeedsReportParams
from stages.evaluate.summary_report import SummaryParams
from stages.evaluate.table3 import TrajectoryMethod
from stages.evaluate.tracking_report import TrackingEvalParams
from stages.geometry.rangemap import get_preset as range_preset
from stages.ingest.discover import SOURCES_WITH_BOXES
from stages.ingest.stage import Source
from stages.simulate.config import SimulateParams, preset_params
from stages.simulate.stage import raw_drives_dir
from stages.spfnet.config import TrainParams
from stages.spfnet.presets import get_preset as train_preset
from stages.trajectories.train import TrainForecasterParams


def known_preset(resolve: Callable[[str], object]) -> AfterValidator:
    """A field check that ``resolve(name)`` knows the preset name: its InputError (a ValueError) becomes
    a pydantic ValidationError naming the field."""

    def check(name: str) -> str:
        resolve(name)
        return name

    return AfterValidator(check)


# preset names, each checked against its registry when a config is built
SimulatePreset = Annotated[str, known_preset(preset_params)]
RangeMapPreset = Annotated[str, known_preset(range_preset)]
TrainPreset = Annotated[str, known_preset(train_preset)]
DetectorPreset = Annotated[str, known_preset(detector_preset)]


class ReproduceConfig(StageParams):
    """One named end-to-end setting: which data, which range map, which model, which baselines.

    Every preset and baseline name is resolved when the config is built, so a typo fails at once
    (a pydantic ValidationError naming the field), before anything is simulated or trained.
    """

    simulate: SimulatePreset
    """Simulator dataset preset (stages.simulate.config.PRESETS)."""
    range_map: RangeMapPreset
    """Range-map preset of the frames tables (stages.geometry.rangemap.PRESETS)."""
    train: TrainPreset
    """SPFNet training preset (stages.spfnet.presets.PRESETS); it fixes M and N."""
    extra_train: tuple[TrainPreset, ...] = ()
    """More SPFNet candidates trained on the same data with the same window (e.g. another decoder); each gets
    its own rows in Table 1, labelled with its preset. The candidate with the lowest validation CD (first seed)
    leads: its forecasts feed SPF2 and the detector's fine-tuning, and later seeds train only it."""
    test_sequences: int
    """Drives held out for testing (the first ones by name, fixed as data grows)."""
    baselines: tuple[str, ...] = ("identity", "gt-ego", "align-icp", "est-ego", "sceneflow", "true-ego")
    """Baselines of Table 1: the paper's five and the oracle True-Ego (true future ego motion; reported as
    an oracle, never ranked)."""
    horizons: tuple[float, ...] = (1.0, 3.0)
    """Report horizons in seconds."""
    drives: int | None = None
    """Number of simulated drives (None: the simulate preset's)."""
    frames_per_drive: int | None = None
    """Frames per simulated drive (None: the simulate preset's)."""
    epochs: int | None = None
    """SPFNet training epochs (None: the training preset's)."""
    emd_points: int = 2048
    """Subsample size of each cloud for the exact EMD (the report states it)."""
    eval_origin_stride: int = 1
    """Score windows whose origin frame is a multiple of this (1: every window)."""
    detector_preset: DetectorPreset | None = None
    """Learned detector (stages.detect.presets) trained on the training drives and fine-tuned on SPFNet
    forecasts of them: the headline rows (pretrained on real scans, fine-tuned on forecasts). None: the
    label-free clustering detector is the headline."""
    detector_epochs: int | None = Field(None, ge=1)
    """Training epochs of the learned detector (None: the detector preset's)."""
    finetune: FinetuneParams = FinetuneParams()
    """Fine-tuning of the learned detector on forecasts."""
    forecast_then_detect: tuple[str, ...] = ("identity", "gt-ego", "sceneflow")
    """Baselines (of ``baselines``) whose forecasts also feed forecast-then-detect, besides SPFNet."""
    detection_eval: DetectionEvalParams = DetectionEvalParams()
    """The ground area (sensor frame) and visibility rule of the AP table and of the tracking table: every
    detector and every tracker is scored on it."""
    threads: ThreadCounts | None = None
    """Thread counts of torch, numba and BLAS, set before any work and part of the trained models' versions
    (stages.core.threads); None: each library's default (results then depend on the machine's core count)."""
    seed: int = Field(0, ge=0)
    """Seed of every seeded stage (SPFNet, the learned detector and its fine-tuning, the trajectory LSTMs):
    seed 0 is each stage's own default."""
    train_extra: bool = True
    """Whether this run trains the ``extra_train`` presets (a multi-seed run trains them with its first seed
    only); their forecasts keep the same labels either way."""
    seeds: int = Field(1, ge=1)
    """Training seeds run (``seed``, ``seed + 1``, ...); more than one puts every headline number on the
    front page as mean ± std over them (stages.evaluate.seeds_report), each seed's page in ``seed-N/``. The
    ``extra_train`` presets are trained with the first seed only."""
    clustering_forecasters: tuple[str, ...] | None = None
    """With a learned headline detector, the scan forecasters (labels, e.g. ``SPFNet``) whose clustering
    rows are kept too (None: all)."""
    source: Source = "kitti-raw"
    """Raw format of the drives (stages.ingest): ``kitti-raw`` (simulated when no folder is given) or
    ``nuscenes`` from a folder. ``kitti-odometry`` and ``folder`` carry no boxes, which the detector and the
    tracking and trajectory tables need: the flows refuse them up front (:func:`check_source`)."""

    @field_validator("baselines")
    @classmethod
    def _known_baselines(cls, names: tuple[str, ...]) -> tuple[str, ...]:
        unknown = [n for n in names if n not in METHODS]
        if unknown:
            raise ValueError(f"unknown baselines {unknown}; known: {', '.join(METHODS)}")
        return names

    def simulate_params(self) -> SimulateParams:
        overrides = {"drives": self.drives, "frames_per_drive": self.frames_per_drive}
        return preset_params(self.simulate).model_copy(update={k: v for k, v in overrides.items() if v})

    def scan_eval_params(self, out_dir: str, dask_address: str | None) -> ScanEvalParams:
        """The scan evaluation of the run's horizons, its report files copied to ``out_dir``."""
        return ScanEvalParams(
            horizons=self.horizons,
            emd_points=self.emd_points,
            origin_stride=self.eval_origin_stride,
            out_dir=out_dir,
            dask_address=dask_address,
        )

    def detector_params(self) -> TrainDetectorParams:
        """The learned detector's training preset with the run's epochs (when set) and seed (call only with
        ``detector_preset`` set)."""
        epochs = {"epochs": self.detector_epochs} if self.detector_epochs else {}
        params = detector_preset(str(self.detector_preset), **epochs)
        return params.model_copy(update={"optim": params.optim.model_copy(update={"seed": params.optim.seed + self.seed})})

    def finetune_params(self) -> FinetuneParams:
        return self.finetune.model_copy(update={"seed": self.finetune.seed + self.seed})

    def forecaster_params(self, past: int, future: int, stochastic: bool) -> TrainForecasterParams:
        """A trajectory LSTM's training with the run's seed."""
        params = TrainForecasterParams(past=past, future=future, stochastic=stochastic)
        return params.model_copy(update={"train": params.train.model_copy(update={"seed": params.train.seed + self.seed})})

    def with_seed(self, seed: int, lead: str | None = None) -> ReproduceConfig:
        """This setting as the one-seed run of ``seed``. The first seed trains every candidate (``train`` and
        ``extra_train``); a later one only ``lead``, the candidate the first seed's validation CD chose."""
        update: dict[str, Any] = {"seed": seed, "seeds": 1, "train_extra": seed == self.seed}
        if lead is not None:
            update["train"] = lead
        return self.model_copy(update=update)

    def tracking_eval_params(self) -> TrackingEvalParams:
        """The tracking evaluation on the AP table's area and visibility rule."""
        area = self.detection_eval
        return TrackingEvalParams(x_range=area.x_range, y_range=area.y_range, min_points=area.min_points)

    def _spfnet(self, name: str) -> TrainParams:
        """SPFNet training preset ``name`` with the run's epochs (when set) and seed."""
        params = train_preset(name, **({"epochs": self.epochs} if self.epochs else {}))
        return params.model_copy(update={"optim": params.optim.model_copy(update={"seed": params.optim.seed + self.seed})})

    def train_params(self) -> TrainParams:
        return self._spfnet(self.train)

    def all_train_params(self) -> list[TrainParams]:
        """The main and the extra training presets (epochs and seed alike); all must share the window."""
        presets = [self._spfnet(name) for name in (self.train, *(self.extra_train if self.train_extra else ()))]
        if any(p.window != presets[0].window for p in presets):
            raise ValueError(f"training presets {[p.preset for p in presets]} must share one window (M, N)")
        return presets


def spfnet_choice(config: ReproduceConfig, lead: str) -> str | None:
    """The front page's sentence on which SPFNet candidate leads (None with a single candidate)."""
    if not config.extra_train:
        return None
    candidates = ", ".join(f"`{name}`" for name in (config.train, *config.extra_train))
    return (f"SPFNet's headline rows and the forecasts that SPF2 detects on come from `{lead}`, the lowest "
            f"validation CD of the candidates {candidates} (first seed, validation drives of the training split; "
            "the test drives play no part in the choice); later seeds train only it.")


def variant(base: ReproduceConfig, **changes: Any) -> ReproduceConfig:
    """``base`` with some fields changed, validated again (so every preset name of it is resolved)."""
    return ReproduceConfig.model_validate({**base.model_dump(), **changes})


TINY_CLUSTERING = ReproduceConfig(
    simulate="tiny",
    drives=6,
    range_map="tiny-32x512",
    train="tiny-ego",
    extra_train=("tiny",),
    test_sequences=1,
    horizons=(0.5,),
    emd_points=1024,
    eval_origin_stride=5,
    threads=ThreadCounts(),
    seeds=3,
)
TINY = variant(
    TINY_CLUSTERING, detector_preset="tiny", finetune=FinetuneParams(origin_stride=5),
    detection_eval=DetectionEvalParams(x_range=(-25.6, 25.6), y_range=(-25.6, 25.6)),
)
"""AP is scored over the `tiny` detector's grid (+-25.6 m), where it can see: over +-40 m a third of the test
drive's cars lie outside its grid and count as misses (benchmarks/detect_generalisation.py)."""
KITTI_1S = ReproduceConfig(
    simulate="kitti-like", range_map="paper-120x1024", train="kitti-1s", test_sequences=4, horizons=(1.0,),
    detector_preset="kitti",
)
PRESETS: dict[str, ReproduceConfig] = {
    # tiny: the demo that runs all of it, over 3 training seeds. Two SPFNet candidates, the ego-compensated
    # residual model (tiny-ego) and the Identity-residual one (tiny); the one with the lower validation CD on
    # this split's validation drive leads (flows.tasks.rank_task), the other is a reference row (first seed). The
    # learned pillar detector (pretrained on the training drives, fine-tuned on the leading SPFNet's forecasts
    # of them) is the headline; the clustering detector's rows stay.
    "tiny": TINY,
    # tiny-clustering: the same scans, SPFNet and baselines with only the label-free clustering detector.
    "tiny-clustering": TINY_CLUSTERING,
    # bench: the 1 s horizon (M = N = 10 at 10 Hz) on 24 drives of the `bench-world` simulate preset (the tiny
    # sensor in a world where ego motion matters: terrain, near structure, a moving ego; benchmarks/
    # motion_world.py), 4 test, 20 for training of which SPFNet holds 20% out for validation (16 training
    # drives); three decoder candidates at the same steps (stages.spfnet.presets.BENCH_OPTIM, the ego one at lr
    # 1e-4): ego-compensated residual, Identity-residual and the paper's absolute decoder. The lowest validation CD leads (it feeds
    # SPF2's trajectory rows, 3 seeds), the others are reference rows (first seed); Table 1 against the five
    # baselines, Align-ICP+fill (the ego-residual model's untrained start) and True-Ego (oracle).
    "bench": variant(
        TINY_CLUSTERING, simulate="bench-world", range_map="tiny-32x512", drives=24, train="bench-ego-residual",
        extra_train=("bench-residual", "bench-absolute"), test_sequences=4, horizons=(1.0,),
        baselines=(*TINY_CLUSTERING.baselines[:-1], "align-icp-fill", "true-ego"),
    ),
    "kitti-1s": KITTI_1S,
    "kitti-3s": variant(KITTI_1S, train="kitti-3s", horizons=(1.0, 3.0)),
}


class RunSetting(NamedTuple):
    """What one run of a flow works on, resolved once from the flow's parameters by :func:`resolve_setting`."""

    preset: str
    config: ReproduceConfig
    store: str
    raw: str
    """The drives (``config.source``'s format): the folder given, or the store's folder of the simulate preset's
    KITTI raw drives."""
    simulated: bool
    """No folder was given: the drives are the simulate preset's, simulated into ``raw`` first."""
    report_dir: str
    """``<out_dir>/<preset><suffix>``: where the run's human-readable reports go."""


def resolve_setting(
    preset: str, config: ReproduceConfig | None, store: str, raw_dir: str | None, out_dir: str, suffix: str = "",
    builds: bool = True,
) -> RunSetting:
    """The setting of a run: ``config`` or the preset's (an unknown preset is an InputError), ``raw_dir`` or
    the store's folder of its drives, the report folder. Shared by the reproduce, scaling and retrain flows and
    their cached reruns.

    When the run ``builds``, also sets the config's thread counts (before any Dask worker or training process
    starts); a cached rerun (``builds=False``) computes nothing, so it skips them and the torch and numba
    imports they need (about 3 s of a rerun's start)."""
    config = config or pick_preset(PRESETS, preset, "reproduce")
    check_source(config.source, raw_dir)
    if builds and config.threads is not None:
        apply_threads(config.threads)
    raw = raw_dir or raw_drives_dir(store, config.simulate)
    return RunSetting(preset, config, store, raw, raw_dir is None, os.path.join(out_dir, preset + suffix))


def check_source(source: str, raw_dir: str | None) -> None:
    """InputError, before any work, when a flow cannot run on drives of ``source`` in ``raw_dir``: only KITTI
    raw drives are simulated, and a source without boxes leaves nothing to detect, track or score."""
    if source == "kitti-raw":
        return
    if raw_dir is None:
        raise InputError(f"--source {source}: give --raw-dir, the folder of its drives (only KITTI raw drives are "
                         "simulated)")
    if source not in SOURCES_WITH_BOXES:
        raise InputError(f"--source {source}: the drives in {raw_dir} have no ground-truth boxes ({source} carries "
                         "none), and the flow detects, tracks and scores boxes; forecast them without labels with "
                         f"`spf2 ingest --source {source}`, `spf2 train` and `spf2 forecast`")


class SeedRun(NamedTuple):
    """What one seed's run of the pipeline gives: the summary (every artifact version and the report folder) and
    what each row of its trajectory table is (the front page over seeds lists them again)."""

    summary: dict[str, object]
    methods: dict[str, TrajectoryMethod]


def run_pipeline(
    run: RunSetting, nproc: int, address: str | None, call: Callable[..., Any] = as_prefect_task
) -> SeedRun:
    """The stage calls of the reproduce flow, all data-parallel ones on the Dask scheduler at ``address``.

    When ``run.simulated``, first make sure ``run.raw`` holds the preset's simulated drives.
    ``call(task, *args)`` runs each task (a Prefect task run, its plain body, or a node of a plan: flows.graph).
    """
    config, store, report_dir = run.config, run.store, run.report_dir
    raw = call(simulate_task, config.simulate_params(), run.raw, address) if run.simulated else run.raw
    dataset = call(ingest_task, store, raw, config.source, config.range_map, address)
    train_set, test_set = call(split_task, store, dataset, config.test_sequences)
    all_params = config.all_train_params()
    torch_threads = config.threads.torch if config.threads else None
    trained = [call(train_task, store, params, train_set, nproc, torch_threads) for params in all_params]
    ranked = call(rank_task, store, trained)
    models, all_params = [trained[i] for i in ranked], [all_params[i] for i in ranked]
    model, window = models[0], all_params[0].window
    labels = [f"SPFNet-RM ({p.preset})" if config.extra_train else None for p in all_params]
    forecasts = [call(forecast_task, store, m, test_set, address, label) for m, label in zip(models, labels, strict=True)]
    baselines = {
        method: call(baseline_task, store, method, window.past, window.future, test_set, address)
        for method in config.baselines
    }
    forecasts += list(baselines.values())
    scan_eval = config.scan_eval_params(os.path.join(report_dir, "scans"), address)
    scans = call(evaluate_scans_task, store, forecasts, scan_eval)
    forecaster_params = tuple(config.forecaster_params(window.past, window.future, flag) for flag in (False, True))
    lstm, stochastic = (call(train_forecaster_task, store, params, train_set) for params in forecaster_params)
    scan_forecasts = {"SPFNet": forecasts[0]} | {
        LABELS[m]: baselines[m] for m in config.forecast_then_detect if m in baselines
    }
    detectors = [DetectorSetup("clustering", "clustering", "clustering", headline=True)]
    pretrained_on_forecasts = {}
    if config.detector_preset:
        pretrained = call(train_detector_task, store, config.detector_params(), train_set, nproc, torch_threads)
        train_forecasts = call(forecast_task, store, model, train_set, address)
        finetuned = call(finetune_detector_task, store, config.finetune_params(), pretrained, train_forecasts, nproc,
                         torch_threads)
        detectors = [
            DetectorSetup("learned, fine-tuned on forecasts", pretrained, finetuned, headline=True),
            DetectorSetup("clustering", "clustering", "clustering", forecasters=config.clustering_forecasters),
        ]
        pretrained_on_forecasts = {"learned, pretrained: SPFNet forecasts": call(
            detect_task, store, pretrained, forecasts[0], address
        )}
    gt_trained = Forecasters(lstm, stochastic, "trained on ground-truth tracks")
    predictions, methods, tracks, scored = trajectory_pipelines(
        detectors, store, (train_set, test_set), window, scan_forecasts, gt_trained, forecaster_params, address, call
    )
    detection_report = call(
        evaluate_detections_task, store, config.detection_eval, {**scored, **pretrained_on_forecasts}
    )
    trajectories = call(
        evaluate_trajectories_task, store, predictions, os.path.join(report_dir, "trajectories"),
    )
    tracking = call(
        evaluate_tracking_task, store, config.tracking_eval_params(), test_set, tracks
    )
    summary_params = SummaryParams(
        title=os.path.basename(report_dir), methods=methods, detector=", ".join(d.label for d in detectors),
        spfnet_choice=spfnet_choice(config, all_params[0].preset),
    )
    front_page = call(
        summary_report_task, store, summary_params, scans, trajectories, tracking, detection_report, report_dir,
        tuple(models),
    )
    return SeedRun({
        "dataset": dataset,
        "train_dataset": train_set,
        "test_dataset": test_set,
        "model": model,
        "lead_preset": all_params[0].preset,
        "models": models,
        "forecasts": forecasts,
        "scan_report": scans,
        "trajectory_forecasters": {"lstm": lstm, "stochastic-lstm": stochastic},
        "trajectories": predictions,
        "trajectory_report": trajectories,
        "tracks": tracks,
        "tracking_report": tracking,
        "detection_report": detection_report,
        "front_page": front_page,
        "report_dir": report_dir,
    }, methods)


def run_seeded(
    run: RunSetting, nproc: int, address: str | None, call: Callable[..., Any] = as_prefect_task
) -> dict[str, object]:
    """The reproduce flow's stage calls for each of the setting's seeds, and over them the front page.

    One seed: :func:`run_pipeline` as it is. Several: each seed's run (only the seeded stages differ; the
    rest is a cache hit after the first) with its report in ``<report_dir>/seed-N``, then the front page of
    every headline number as mean ± std over the seeds at the top of ``report_dir``.
    """
    config = run.config
    if config.seeds == 1:
        return run_pipeline(run, nproc, address, call).summary
    seeds = tuple(range(config.seed, config.seed + config.seeds))

    def seed_run(seed: int, lead: str | None) -> SeedRun:
        seeded = run._replace(config=config.with_seed(seed, lead), report_dir=os.path.join(run.report_dir, f"seed-{seed}"))
        return run_pipeline(seeded, nproc, address, call)

    first, methods = seed_run(seeds[0], None)
    lead = str(first["lead_preset"])
    per_seed = {seeds[0]: first} | {seed: seed_run(seed, lead).summary for seed in seeds[1:]}
    params = SeedsReportParams(
        title=os.path.basename(run.report_dir), seeds=seeds, methods=methods, spfnet_choice=spfnet_choice(config, lead),
    )
    evaluations = [{"scans": s["scan_report"], "trajectories": s["trajectory_report"],
                    "detection": s["detection_report"], "tracking": s["tracking_report"]} for s in per_seed.values()]
    front_page = call(seeds_report_task, run.store, params, evaluations, run.report_dir)
    return {"seeds": {str(seed): summary for seed, summary in per_seed.items()}, "front_page": front_page,
            "report_dir": run.report_dir}


def publish_summary(run: RunSetting, summary: dict[str, object]) -> dict[str, object]:
    """The run's summary (its preset first), also written to ``summary.json`` in the report folder, beside
    ``config.yaml``: the run's resolved config, which ``spf2 reproduce --config`` reads back."""
    summary = {"preset": run.preset, **summary}
    os.makedirs(run.report_dir, exist_ok=True)
    tmp = os.path.join(run.report_dir, ".summary.json.tmp")
    with open(tmp, "w") as f:
        json.dump(summary, f, indent=2)
    os.replace(tmp, os.path.join(run.report_dir, "summary.json"))
    tmp = os.path.join(run.report_dir, ".config.yaml.tmp")
    with open(tmp, "w") as f:
        f.write(config_yaml(run.config, run.preset))
    os.replace(tmp, os.path.join(run.report_dir, "config.yaml"))
    return summary
