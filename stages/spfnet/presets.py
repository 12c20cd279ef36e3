"""Named training presets: the paper's settings, the CPU-sized `tiny` ones and the `bench` pair.

Paper presets use the supplement's network (120 x 1024 range maps, 1024-d features, 2-layer LSTM),
Adam with lr 1e-4, betas (0.9, 0.999), batch 16, 30 epochs, lambda1 = lambda2 = 0.1. They differ in the
window: KITTI 1 s / 3 s are 10 / 30 frames at 10 Hz, nuScenes keyframes 1 s / 3 s are 2 / 6 frames.
Each has a `-residual` twin that decodes corrections to the last observed range map instead of the
map itself (our addition). The `tiny` preset uses the residual output because it starts at the Identity
forecast, which matters at a demo budget: after 228 steps (8 simulated tiny drives, 6 epochs of batch
8, lr 1e-3 cosine to zero) the paper's absolute output stood at validation CD 10.3 m^2 against
Identity's 1.02 and the residual one at 0.81 - an under-trained absolute model (an overfit run of it
kept falling, and a per-pixel mean map scores 8.43), not a limit of the paper's decoder. `tiny-ego` is
`tiny` with the ego-residual output (corrections to the last scan warped by the past ICP ego motion,
so it starts at the Align-ICP forecast). The `bench` presets train the absolute, residual and
ego-residual decoders for the same steps; the ego-residual one starts from the filled Align-ICP forecast
at lr 1e-4 (stages/spfnet/README.md).
"""

from __future__ import annotations

from stages.core.config import pick_preset
from stages.spfnet.config import ModelConfig, OptimConfig, TrainParams, WindowConfig

PAPER_MODEL = ModelConfig()
PAPER_OPTIM = OptimConfig()

TINY_MODEL = ModelConfig(
    channels=(8, 16, 16, 32, 32, 64, 64, 128),
    strides=((2, 2), (1, 2), (1, 2), (2, 2), (2, 2), (2, 2), (2, 2), (1, 2)),
    feature_dim=256,
    range_scale_m=80.0,
    output="residual",
)
TINY_OPTIM = OptimConfig(epochs=8, batch_size=8, lr=1e-3, lr_schedule="cosine", checkpoint_every_steps=10)

BENCH_OPTIM = OptimConfig(epochs=4, batch_size=8, lr=1e-3, lr_schedule="constant", checkpoint_every_steps=20)
"""The `bench` budget: 4 epochs of batch 8 at a constant Adam lr 1e-3 (the paper's optimiser at the rate
that kept the absolute decoder's overfit run falling; the paper's 1e-4 moves too little in this budget).
On 16 training drives of 60 frames with M = N = 10 that is 4 x 82 = 328 steps per decoder, sized so
that both decoders train in about 60 minutes on 2 cores (estimated from benchmarks/train.py step times,
not timed end to end)."""

BENCH_EGO_BASE = {"absolute": "warp", "residual": "warp", "ego-residual": "warp-fill"}
"""ModelConfig.ego_base of the `bench` decoders (only the ego-residual one reads it). The ego-residual model starts from the Align-ICP forecast with its empty pixels filled from the last
scan. Chosen on four `bench-world` drives outside the test set (21-24, every 10th origin, untrained: the base
itself), where the filled base scored CD 0.965 m^2 and EMD 1.594 m (1,024 points) against 1.140 and 2.805 for
the plain warp and 1.449 and 1.686 for Identity: the warp leaves 30% of the pixels empty (11.2k of 16.1k points).
On `tiny`'s flat world the plain warp stays (`tiny-ego`; stages/spfnet/README.md)."""

BENCH_EGO_OPTIM = BENCH_OPTIM.model_copy(update={"lr": 1e-4})
"""The `bench` ego-residual decoder's budget: the same steps at lr 1e-4 (the paper's rate). It starts at the
filled Align-ICP forecast, which lr 1e-3 left in 120 steps (validation CD 0.655 -> 0.736 m^2, EMD 1.529 ->
1.611 m) and lr 1e-4 kept and improved on CD (0.644, EMD 1.544); benchmarks/ego_base.py, seed 0, on
validation drives outside bench's test set."""

TINY_POINT_MODEL = ModelConfig(
    kind="point",
    feature_dim=128,
    point_local=(8, 16, 32, 64, 64),
    point_global=(128, 128, 128),
    max_input_points=2048,
    num_output_points=2048,
    point_decoder_hidden=(256,),
)


def _paper(name: str, frames: int) -> TrainParams:
    """A paper preset observing and predicting `frames` frames."""
    return TrainParams(
        preset=name, model=PAPER_MODEL, window=WindowConfig(past=frames, future=frames), optim=PAPER_OPTIM
    )


def _residual(params: TrainParams) -> TrainParams:
    """The same preset with the residual range output (starts from the Identity forecast)."""
    model = params.model.model_copy(update={"output": "residual"})
    return params.model_copy(update={"preset": f"{params.preset}-residual", "model": model})


_PAPER = [_paper("kitti-1s", 10), _paper("kitti-3s", 30), _paper("nuscenes-1s", 2), _paper("nuscenes-3s", 6)]

PRESETS: dict[str, TrainParams] = {
    **{p.preset: p for p in _PAPER},
    **{r.preset: r for r in map(_residual, _PAPER)},
    "tiny": TrainParams(
        preset="tiny", model=TINY_MODEL, window=WindowConfig(past=5, future=5, stride=1), optim=TINY_OPTIM
    ),
    "tiny-ego": TrainParams(
        preset="tiny-ego",
        model=TINY_MODEL.model_copy(update={"output": "ego-residual"}),
        window=WindowConfig(past=5, future=5, stride=1),
        optim=TINY_OPTIM,
    ),
    **{
        f"bench-{output}": TrainParams(
            preset=f"bench-{output}",
            model=TINY_MODEL.model_copy(update={"output": output, "ego_base": BENCH_EGO_BASE[output]}),
            window=WindowConfig(past=10, future=10, stride=1, val_stride=2),
            optim=BENCH_EGO_OPTIM if output == "ego-residual" else BENCH_OPTIM,
        )
        for output in ("absolute", "residual", "ego-residual")
    },
    "tiny-point": TrainParams(
        preset="tiny-point",
        model=TINY_POINT_MODEL,
        window=WindowConfig(past=5, future=5, stride=1),
        optim=TINY_OPTIM.model_copy(update={"lambda1": 0.0, "lambda2": 0.0}),
    ),
}


def get_preset(name: str, **optim_overrides: object) -> TrainParams:
    """The preset `name` (InputError listing the known ones if unknown), with optimiser fields replaced.

    Example: ``get_preset("tiny", epochs=2)``.
    """
    params = pick_preset(PRESETS, name, "training")
    if not optim_overrides:
        return params
    optim = OptimConfig.model_validate({**params.optim.model_dump(), **optim_overrides})
    return params.model_copy(update={"optim": optim})
