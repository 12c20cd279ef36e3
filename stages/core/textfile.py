"""Users' text files (KITTI labels, results, calibration, oxts, poses, timestamps), read as UTF-8.

A file with bytes that are not UTF-8 (a binary file given by mistake, a label file saved in another
encoding) is one InputError naming the file and the line of the first such byte, not a traceback.
"""

from __future__ import annotations

from pathlib import Path

from stages.core.errors import InputError


def read_text(path: str | Path) -> str:
    """The text of the UTF-8 file `path`; InputError naming file and line at the first non-UTF-8 byte.

    A missing file raises FileNotFoundError (the command line shows it as one line, too).
    """
    data = Path(path).read_bytes()
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as err:
        line = data.count(b"\n", 0, err.start) + 1
        raise InputError(
            f"{path}:{line}: not UTF-8 text (byte 0x{data[err.start]:02x} at offset {err.start}); "
            "is it the right file?"
        ) from None
