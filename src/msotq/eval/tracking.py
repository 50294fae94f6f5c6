"""Target-following metrics (Follow-Bench style), from a run's logged time series.

Ground truth enters here and only here: `tracked` means the tracker claimed the target and
its estimate lay within `tolerance_m` of the true target position, so a confident but wrong
track does not count; one near an actor instead is an identity switch.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class TrackingMetrics:
    duration_s: float
    longest_tracked_s: float
    total_tracked_s: float
    tracked_fraction: float
    visible_fraction: float  # fraction of time with a detection of the target
    mean_following_distance_m: float
    max_following_distance_m: float
    losses: int
    median_reacquire_s: float  # nan when the target was never lost
    max_reacquire_s: float
    # Each reacquisition's time, in order: a sweep pools these (the median over every
    # reacquisition is not the median of the runs' medians).
    reacquire_s: tuple[float, ...] = ()

    def to_dict(self) -> dict[str, float | list[float]]:
        d = asdict(self)
        d["reacquire_s"] = list(self.reacquire_s)
        return d


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) index ranges where mask is True."""
    m = np.concatenate([[False], mask.astype(bool), [False]])
    d = np.diff(m.astype(np.int8))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def tracked_mask(claimed: np.ndarray, est_xy: np.ndarray, gt_xy: np.ndarray, tolerance_m: float = 0.5) -> np.ndarray:
    err = np.linalg.norm(np.asarray(est_xy) - np.asarray(gt_xy), axis=1)
    return np.asarray(claimed, dtype=bool) & np.isfinite(err) & (err <= tolerance_m)


def _durations(stamps_s: np.ndarray) -> np.ndarray:
    """Each stamp's share of the time: up to the next stamp, the median step for the last."""
    t = np.asarray(stamps_s, dtype=np.float64)
    if t.ndim != 1 or len(t) < 2:
        raise ValueError("tracking metrics: need at least two stamps")
    return np.diff(t, append=t[-1] + np.median(np.diff(t)))


def time_fraction(stamps_s: np.ndarray, mask: np.ndarray) -> float:
    """The fraction of the run's time where `mask` holds."""
    dt = _durations(stamps_s)
    return float(dt[np.asarray(mask, dtype=bool)].sum() / dt.sum())


@dataclass(frozen=True)
class IdentitySwitches:
    """Log ticks where a claimed track lay within the tolerance of an actor and not of the target."""

    ticks: int
    episodes: int  # runs of consecutive such ticks
    time_s: float
    ticks_by_kind: dict[str, int]  # the nearest actor's kind at each such tick

    def to_dict(self) -> dict:
        return asdict(self)


def identity_switches(stamps_s: np.ndarray, claimed: np.ndarray, est_xy: np.ndarray, target_xy: np.ndarray,
                      actors_xy: np.ndarray, actor_kinds: tuple[str, ...], tolerance_m: float = 0.5) -> IdentitySwitches:
    """`actors_xy` (T, N, 2): each actor's true position at each stamp, in the order of `actor_kinds`."""
    dt = _durations(stamps_s)
    est = np.asarray(est_xy, dtype=np.float64)
    actors = np.asarray(actors_xy, dtype=np.float64).reshape(len(est), len(actor_kinds), 2)
    err_target = np.linalg.norm(est - np.asarray(target_xy), axis=1)
    on_target = np.isfinite(err_target) & (err_target <= tolerance_m)
    d = np.linalg.norm(est[:, None, :] - actors, axis=2)  # NaN where the estimate is
    d = np.where(np.isfinite(d), d, np.inf)
    nearest = np.argmin(d, axis=1) if len(actor_kinds) else np.zeros(len(est), dtype=int)
    near_actor = (d.min(axis=1) <= tolerance_m) if len(actor_kinds) else np.zeros(len(est), dtype=bool)
    switched = np.asarray(claimed, dtype=bool) & near_actor & ~on_target
    by_kind: dict[str, int] = {}
    for i in np.flatnonzero(switched):
        by_kind[actor_kinds[nearest[i]]] = by_kind.get(actor_kinds[nearest[i]], 0) + 1
    return IdentitySwitches(ticks=int(switched.sum()), episodes=len(_runs(switched)),
                            time_s=float(dt[switched].sum()), ticks_by_kind=by_kind)


def tracking_metrics(stamps_s: np.ndarray, tracked: np.ndarray, visible: np.ndarray,
                     robot_xy: np.ndarray, target_xy: np.ndarray, min_loss_s: float = 0.5) -> TrackingMetrics:
    """Metrics over (possibly non-uniform) stamps. A loss is a gap in `tracked` longer than `min_loss_s`;
    its length is the time to reacquire; a gap open at the end is a loss but not in the reacquisition figures."""
    t = np.asarray(stamps_s, dtype=np.float64)
    dt = _durations(t)
    tracked = np.asarray(tracked, dtype=bool)
    visible = np.asarray(visible, dtype=bool)
    duration = float(dt.sum())
    runs = _runs(tracked)
    longest = max((float(dt[a:b].sum()) for a, b in runs), default=0.0)
    total = float(dt[tracked].sum())
    gaps = _runs(~tracked)
    losses, reacquire = 0, []
    for a, b in gaps:
        gap_s = float(dt[a:b].sum())
        if a == 0 and not tracked[:b].any():
            continue  # not yet acquired at the start: not a loss
        if gap_s < min_loss_s:
            continue
        losses += 1
        if b < len(t):
            reacquire.append(gap_s)
    dist = np.linalg.norm(np.asarray(robot_xy) - np.asarray(target_xy), axis=1)
    return TrackingMetrics(
        duration_s=duration,
        longest_tracked_s=longest,
        total_tracked_s=total,
        tracked_fraction=total / duration if duration > 0 else 0.0,
        visible_fraction=float(dt[visible].sum() / duration) if duration > 0 else 0.0,
        mean_following_distance_m=float(np.average(dist, weights=dt)),
        max_following_distance_m=float(dist.max()),
        losses=losses,
        median_reacquire_s=float(np.median(reacquire)) if reacquire else float("nan"),
        max_reacquire_s=float(max(reacquire)) if reacquire else float("nan"),
        reacquire_s=tuple(reacquire),
    )
