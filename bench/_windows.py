"""Shared by the detector measurements: the model's error against truth per time window."""

from __future__ import annotations

import numpy as np


def print_error_windows(
    errors: list[tuple[float, float]], window_s: int = 20, *, counts: bool = False
) -> None:
    """One line per window of (time s, error m) pairs: median error, share under 0.5 m."""
    e = np.array(errors, dtype=float).reshape(-1, 2)
    if not e.size:
        return
    t, err = e[:, 0], e[:, 1]
    for lo in range(0, int(t[-1]) + 1, window_s):
        sel = (t >= lo) & (t < lo + window_s)
        if sel.any():
            n = f" (n={sel.sum()})" if counts else ""
            print(f"  t {lo:3d}-{lo + window_s:3d} s: median error {np.median(err[sel]):.2f} m, "
                  f"< 0.5 m {np.mean(err[sel] < 0.5):.0%}{n}")  # fmt: skip
