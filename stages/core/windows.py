"""Windows of M past and N future frames over a sequence (shared by spfnet, baselines and evaluate).

A window is M + N consecutive frames of one sequence: frame indices step by exactly 1 and no time
step is longer than ``max_gap_factor`` times the sequence's median frame interval, so a window
never crosses a sequence boundary or a timestamp gap. Windows start every ``stride`` frames. The
origin of a window is its last past frame; future step s (1..N) is the frame s after the origin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.core.errors import InputError


@dataclass(frozen=True)
class Window:
    """One window: ``rows`` index the sequence's frames table (sorted by frame), M past then N future."""

    sequence: str
    rows: tuple[int, ...]
    past: int

    @property
    def past_rows(self) -> tuple[int, ...]:
        return self.rows[: self.past]

    @property
    def future_rows(self) -> tuple[int, ...]:
        return self.rows[self.past :]

    @property
    def origin_row(self) -> int:
        return self.rows[self.past - 1]


def contiguous_steps(frames: np.ndarray, timestamps: np.ndarray, max_gap_factor: float) -> np.ndarray:
    """(F-1,) bool: True where frame i -> i+1 is a regular step (index + 1, no long time gap).

    ``frames`` (F,) int and ``timestamps`` (F,) float64 seconds, sorted by frame.
    """
    frames = np.asarray(frames, dtype=np.int64)
    timestamps = np.asarray(timestamps, dtype=np.float64)
    if len(frames) < 2:
        return np.zeros(0, dtype=bool)
    dt = np.diff(timestamps)
    if np.any(dt <= 0):
        bad = int(np.argmax(dt <= 0))
        raise InputError(f"timestamps must increase with frame; frame {frames[bad + 1]} does not")
    limit = max_gap_factor * float(np.median(dt))
    return (np.diff(frames) == 1) & (dt <= limit)


def find_windows(
    sequence: str,
    frames: np.ndarray,
    timestamps: np.ndarray,
    past: int,
    future: int,
    stride: int = 1,
    max_gap_factor: float = 1.5,
) -> list[Window]:
    """All windows of ``past`` + ``future`` regular consecutive frames, starting every ``stride`` rows.

    ``frames`` (F,) and ``timestamps`` (F,) of one sequence, sorted by frame.
    """
    if past < 1 or future < 0 or stride < 1:
        raise InputError(f"window needs past >= 1, future >= 0, stride >= 1; got {past}, {future}, {stride}")
    length = past + future
    ok = contiguous_steps(frames, timestamps, max_gap_factor).astype(np.int64)
    # broken[i] = number of irregular steps among the first i steps
    broken = np.concatenate([[0], np.cumsum(1 - ok)])
    windows = []
    for start in range(0, len(frames) - length + 1, stride):
        if broken[start + length - 1] - broken[start] == 0:
            windows.append(Window(sequence, tuple(range(start, start + length)), past))
    return windows
