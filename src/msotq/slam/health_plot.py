"""The fused run's `health.png`: each odometry's health per keyframe over time.

One panel per odometry: its whitened chi against the IMU prediction (log scale), green where fused,
red where gated out, orange where kept as the least inconsistent, the threshold dashed. No pose is
shaded grey, an invalid one a black cross; the first keyframe, the anchor, is left out.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from msotq.slam.fusion import SOURCES, OdometryHealth

_CHI_RANGE = (1e-2, 1e3)  # chi is clipped into the panel's range


def missing_spans(keyframe_stamps_s: np.ndarray, present: np.ndarray) -> list[tuple[float, float]]:
    """[t_first, t_last] of each run of consecutive keyframes where `present` is False."""
    spans: list[tuple[float, float]] = []
    start = None
    for t, ok in zip(keyframe_stamps_s, present):
        if not ok and start is None:
            start = last = float(t)
        elif not ok:
            last = float(t)
        elif start is not None:
            spans.append((start, last))
            start = None
    if start is not None:
        spans.append((start, last))
    return spans


def plot_health(health: Sequence[OdometryHealth], keyframe_stamps_s: np.ndarray, chi_threshold: float,
                path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kf = np.asarray(keyframe_stamps_s, dtype=np.float64)
    t0 = float(kf[0]) if len(kf) else 0.0
    kf = kf[1:]
    period = float(np.median(np.diff(kf))) if len(kf) > 1 else 0.1
    fig, axs = plt.subplots(len(SOURCES), 1, figsize=(10, 2.4 * len(SOURCES)), sharex=True, squeeze=False)
    for ax, source in zip(axs[:, 0], SOURCES):
        rows = [h for h in health if h.source == source]
        stamps = np.array([h.stamp_s for h in rows])
        present = np.isin(np.round(kf, 6), np.round(stamps, 6)) if len(stamps) else np.zeros(len(kf), bool)
        spans = missing_spans(kf, present)
        for i, (a, b) in enumerate(spans):
            ax.axvspan(a - t0 - period / 2, b - t0 + period / 2, color="0.85", lw=0,
                       label="no pose" if i == 0 else None)
        checked = [h for h in rows if np.isfinite(h.chi)]
        groups = (("fused", "tab:green", lambda h: h.ok),
                  ("gated out", "tab:red", lambda h: not h.ok and "gated" in h.reason),
                  ("kept (least inconsistent)", "tab:orange", lambda h: not h.ok and "kept" in h.reason))
        for label, colour, pick in groups:
            sel = [h for h in checked if pick(h)]
            if sel:
                ax.scatter([h.stamp_s - t0 for h in sel], np.clip([h.chi for h in sel], *_CHI_RANGE), s=4,
                           color=colour, label=f"{label} ({len(sel)})")
        invalid = [h for h in rows if not np.isfinite(h.chi)]
        if invalid:
            ax.scatter([h.stamp_s - t0 for h in invalid], [_CHI_RANGE[1] * 0.7] * len(invalid), marker="x",
                       color="k", s=16, label=f"invalid ({len(invalid)})")
        ax.axhline(chi_threshold, color="k", ls="--", lw=0.8, label=f"gate (chi {chi_threshold:g})")
        ax.set_yscale("log")
        ax.set_ylim(*_CHI_RANGE)
        ax.set_ylabel(f"{source}: chi")
        n_missing = int((~present).sum())
        ax.set_title(f"{source}: {sum(h.ok for h in rows)} of {len(kf)} keyframes fused, "
                     f"{sum(not h.ok for h in rows)} unhealthy, {n_missing} without a pose", fontsize=9)
        ax.legend(loc="upper right", fontsize=7, ncol=3)
    axs[-1, 0].set_xlabel("time since the first keyframe [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)
