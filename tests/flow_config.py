"""The smallest end-to-end setting the flow tests run: 3 drives of 20 frames, 1 training epoch."""

from flows.reproduce import ReproduceConfig
from stages.core.threads import ThreadCounts

SMALL = ReproduceConfig(
    simulate="tiny",
    drives=3,
    frames_per_drive=20,
    range_map="tiny-32x512",
    train="tiny",
    epochs=1,
    test_sequences=1,
    baselines=("identity", "gt-ego"),
    horizons=(0.5,),
    emd_points=256,
    threads=ThreadCounts(),
)
