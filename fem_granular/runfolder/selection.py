"""The frame-selection grammar of ``--frames`` and ``--frame``: ``all``, ``first``,
``last``, a frame number, or a Python slice ``A:B[:STEP]``, as frame indices of a run.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .names import FrameSelectionError


def _frame_slice(n_frames: int, text: str) -> list[int]:
    """The frames of ``"A:B[:STEP]"``, a Python slice of ``range(n_frames)``: A and B are
    clamped to the run as Python clamps them (``0:99`` of 5 frames is all 5), STEP must
    not be 0 (a slice that selects no frame is refused by :func:`select_frames`)."""
    parts = text.split(":")
    if len(parts) > 3:
        raise FrameSelectionError(f"frames {text!r}: a range is A:B or A:B:STEP.")
    try:
        start, stop, step = (int(x) if x.strip() else None for x in parts + [""] * (3 - len(parts)))
    except ValueError:
        raise FrameSelectionError(f"frames {text!r}: A, B and STEP in A:B:STEP must be whole "
                                  "numbers (or left out: ::2, 5:).") from None
    if step == 0:
        raise FrameSelectionError(f"frames {text!r}: STEP must not be 0.")
    return list(range(n_frames))[start:stop:step]


def _frames(n: int) -> str:
    return f"{n} frame" if n == 1 else f"{n} frames"


def select_frames(n_frames: int, frames: str | int | Sequence[int]) -> list[int]:
    """The frame indices a selection means.

    Parameters
    ----------
    n_frames : int
        Number of frames in the run.
    frames : str, int or sequence of int
        ``"all"``, ``"first"``, ``"last"``, a frame index (the number in
        ``frame_NNNNNN.vtu``; negative counts from the end, -1 being the last), the same
        as a string (``"3"``), a range ``"A:B"`` or ``"A:B:STEP"`` (a Python slice: frames
        A, A + STEP, ... before B; any part may be left out, ``"::5"``, ``"10:"``; a
        negative A or B counts from the end, a negative STEP goes backwards), or a sequence
        of indices.

    Returns
    -------
    list of int
        Non-negative frame indices, in the order given.

    Raises
    ------
    FrameSelectionError
        An index out of range, a range with STEP 0 or an end outside the run, an empty
        selection, or a selection that is none of the above.

    Examples
    --------
    >>> select_frames(10, "2:8:3"), select_frames(10, "::4"), select_frames(10, "-2:")
    ([2, 5], [0, 4, 8], [8, 9])
    >>> select_frames(4, "last"), select_frames(4, [0, -1])
    ([3], [0, 3])
    """
    if isinstance(frames, str):
        key = frames.strip().lower()
        if key == "all":
            return list(range(n_frames))
        if key in ("last", "first"):
            return [n_frames - 1 if key == "last" else 0]
        if ":" in key:
            out = _frame_slice(n_frames, key)
            if not out:
                raise FrameSelectionError(f"frames {frames!r}: selects none of the run's "
                                          f"{_frames(n_frames)}.")
            return out
        try:
            frames = int(key)
        except ValueError:
            raise FrameSelectionError(f"frames {frames!r}: give all, first, last, a frame "
                                      f"number (0..{n_frames - 1}, or -1 for the last) or a "
                                      "range A:B[:STEP].") from None
    items = [frames] if isinstance(frames, int | np.integer) else list(frames)
    out = []
    for k in items:
        if isinstance(k, bool) or not isinstance(k, int | np.integer):
            raise FrameSelectionError(f"frames: {k!r} is not a frame number.")
        if not -n_frames <= k < n_frames:
            raise FrameSelectionError(f"frames {k}: the run has {_frames(n_frames)}, numbered "
                                      f"0..{n_frames - 1} (negative numbers count from the "
                                      "end).")
        out.append(int(k) % n_frames)
    if not out:
        raise FrameSelectionError("frames: the selection is empty.")
    return out

