"""Fixed suites of closed-loop runs: the tuning set that defaults are tuned on, and the
evaluation set that nobody tunes on (`msotq bench track --suite NAME`).

A suite is a list of cases, each a scenario with its own config overrides and its own bars,
run over the suite's seeds for its duration. The bars are checked on every run, not on a median.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from msotq.config import MsotqConfig, config_to_yaml, with_overrides
from msotq.errors import InputError
from msotq.app.scenario_sweep import Job


@dataclass(frozen=True)
class Bars:
    """What every run of a case must reach; None leaves a figure unchecked."""

    min_tracked_fraction: float = 0.95  # within 0.5 m of the true target
    max_identity_switches: int | None = 0
    max_collisions: int | None = 0  # with walls and blocks
    max_people_collisions: int | None = 0
    max_falls: int | None = 0


@dataclass(frozen=True)
class SuiteCase:
    scenario: str
    overrides: dict[str, Any] = field(default_factory=dict)  # nested config keys over the user's config
    bars: Bars = Bars()


@dataclass(frozen=True)
class Suite:
    name: str
    description: str
    cases: tuple[SuiteCase, ...]
    seeds: tuple[int, ...]
    duration_s: float


SUITES: dict[str, Suite] = {
    "tuning": Suite("tuning", "the seeds every default is tuned on", (SuiteCase("default"),),
                    tuple(range(1, 11)), 300.0),
    "eval": Suite("eval", "held out: no default is tuned on these runs",
                  (SuiteCase("default"), SuiteCase("corridor"), SuiteCase("blocks"), SuiteCase("open"),
                   # The scenario's presets bring four pedestrians, the look-alike and the fast target.
                   SuiteCase("crowd", bars=Bars(min_tracked_fraction=0.90))),
                  (101, 102, 103), 180.0),
}


def get_suite(name: str) -> Suite:
    try:
        return SUITES[name]
    except KeyError:
        raise InputError(f"--suite: expected one of {', '.join(SUITES)}, got {name!r}") from None


def case_config(base: MsotqConfig, case: SuiteCase) -> MsotqConfig:
    """The user's config with the case's scenario and overrides on top."""
    return with_overrides(with_overrides(base, case.overrides), {"sim": {"world": {"scenario": case.scenario}}})


def suite_jobs(suite: Suite, base: MsotqConfig, out_dir: str, seeds: list[int] | None = None,
               duration_s: float | None = None) -> list[Job]:
    """One job per case and seed, each carrying its case's effective config."""
    jobs = []
    for case in suite.cases:
        text = config_to_yaml(case_config(base, case))
        for seed in seeds or suite.seeds:
            jobs.append(Job(case.scenario, seed, duration_s or suite.duration_s, f"{out_dir}/{case.scenario}_seed{seed}",
                            text))
    return jobs


def bar_failures(row: dict, bars: Bars) -> list[str]:
    """Which of the case's bars a run misses, in words; [] when it meets them all."""
    if "error" in row:
        return [f"failed: {row['error']}"]
    out = []
    tracked = row.get("tracked_fraction")
    if tracked is None or not np.isfinite(tracked) or tracked < bars.min_tracked_fraction:
        out.append(f"tracked {_pct(tracked)} < {100 * bars.min_tracked_fraction:.0f} %")
    for key, limit in (("identity_switches", bars.max_identity_switches), ("collisions", bars.max_collisions),
                       ("people_collisions", bars.max_people_collisions), ("falls", bars.max_falls)):
        value = row.get(key)
        if limit is not None and value is not None and value > limit:
            out.append(f"{key.replace('_', ' ')} {value} > {limit}")
        elif limit is not None and value is None:
            out.append(f"{key.replace('_', ' ')} not reported")
    return out


def _pct(x: float | None) -> str:
    return "–" if x is None or not np.isfinite(x) else f"{100 * x:.1f} %"


def suite_markdown(suite: Suite, rows: list[dict]) -> str:
    """One table per case, each run against the case's bars, then the runs that miss one."""
    head = ["seed", "tracked (0.5 m)", "identity switches", "collisions", "with people", "falls",
            "min clearance [m]", "stack CPU [s/s]", "bars"]
    parts = [f"Suite `{suite.name}` ({suite.description}): seeds {', '.join(map(str, suite.seeds))}, "
             f"{suite.duration_s:.0f} s each."]
    for case in suite.cases:
        b = case.bars
        parts += ["", f"### {case.scenario}", "",
                  f"Bars: tracked ≥ {100 * b.min_tracked_fraction:.0f} % every run, identity switches ≤ "
                  f"{b.max_identity_switches}, collisions ≤ {b.max_collisions}, with people ≤ "
                  f"{b.max_people_collisions}, falls ≤ {b.max_falls}.", "",
                  "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for r in (r for r in rows if r["scenario"] == case.scenario):
            miss = bar_failures(r, b)
            if "error" in r:
                parts.append(f"| {r['seed']} | " + " | ".join(["–"] * (len(head) - 2)) + f" | {miss[0]} |")
                continue
            parts.append(f"| {r['seed']} | {_pct(r.get('tracked_fraction'))} | {_v(r.get('identity_switches'))} | "
                         f"{_v(r.get('collisions'))} | {_v(r.get('people_collisions'))} | {_v(r.get('falls'))} | "
                         f"{_v(r.get('min_clearance_static_m'), '{:.2f}')} | "
                         f"{_v(r.get('stack_cpu_s_per_sim_s'), '{:.2f}')} | {'met' if not miss else '; '.join(miss)} |")
    return "\n".join(parts)


def _v(x: Any, fmt: str = "{}") -> str:
    return "–" if x is None or (isinstance(x, float) and not np.isfinite(x)) else fmt.format(x)


def suite_summary(suite: Suite, rows: list[dict]) -> dict:
    """Per case: runs, runs meeting every bar, and the worst tracked fraction."""
    out = {}
    for case in suite.cases:
        mine = [r for r in rows if r["scenario"] == case.scenario]
        tracked = [r["tracked_fraction"] for r in mine if r.get("tracked_fraction") is not None]
        out[case.scenario] = {"runs": len(mine), "runs_meeting_bars": sum(not bar_failures(r, case.bars) for r in mine),
                              "min_tracked_fraction": float(min(tracked)) if tracked else float("nan")}
    return out
