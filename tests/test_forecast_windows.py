"""Windows of M past + N future frames (stages.core.windows): contiguity, gaps, stride."""

import numpy as np
import pytest

from stages.core.errors import InputError
from stages.core.windows import contiguous_steps, find_windows


def test_windows_cover_every_start_with_stride() -> None:
    frames = np.arange(10)
    windows = find_windows("s", frames, frames * 0.1, past=3, future=2, stride=2)
    assert [w.rows[0] for w in windows] == [0, 2, 4]
    w = windows[1]
    assert w.past_rows == (2, 3, 4) and w.future_rows == (5, 6) and w.origin_row == 4 and w.sequence == "s"


def test_windows_never_cross_a_time_gap_or_missing_frame() -> None:
    frames = np.array([0, 1, 2, 3, 4, 6, 7, 8, 9, 10, 11])  # frame 5 missing
    stamps = frames * 0.1
    stamps[8:] += 1.0  # a 1.1 s gap between frames 8 and 9
    steps = contiguous_steps(frames, stamps, 1.5)
    assert steps.tolist() == [True, True, True, True, False, True, True, False, True, True]
    windows = find_windows("s", frames, stamps, past=2, future=1)
    for w in windows:
        assert all(steps[r] for r in w.rows[:-1])
    assert [w.rows[0] for w in windows] == [0, 1, 2, 5, 8]


def test_short_sequence_has_no_window_and_bad_timestamps_raise() -> None:
    assert find_windows("s", np.arange(4), np.arange(4) * 0.1, past=3, future=2) == []
    with pytest.raises(InputError, match="timestamps must increase"):
        find_windows("s", np.arange(4), np.array([0.0, 0.1, 0.1, 0.3]), past=1, future=1)
    with pytest.raises(InputError, match="past >= 1"):
        find_windows("s", np.arange(4), np.arange(4) * 0.1, past=0, future=1)
