"""Where the real KITTI / nuScenes fixture files are: ``shared/fixtures/real`` beside the checkout."""

from pathlib import Path

REAL = Path(__file__).resolve().parents[2] / "shared" / "fixtures" / "real"
