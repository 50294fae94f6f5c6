"""Scenario sweep: many closed-loop runs, in a local process pool or on a Ray cluster.

Each job is one `run_mission` with its own seed, scenario and output folder; the sweep aggregates
success rate and median metrics. `ray_address` switches the same jobs to Ray (`pip install
msotq[ray]`): "local" starts a local instance, anything else goes to `ray.init(address=...)`.
"""

from __future__ import annotations

import json
import traceback
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from msotq.config import MsotqConfig, with_overrides
from msotq.errors import DataError, InputError
from msotq.mission import run_mission


@dataclass(frozen=True)
class Job:
    scenario: str
    seed: int
    duration_s: float
    out_dir: str
    config_yaml: str  # the effective config, so every worker runs exactly the same settings


def parse_seeds(text: str) -> list[int]:
    """'1-5,8,10-12' -> [1, 2, 3, 4, 5, 8, 10, 11, 12]."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            part = part.strip()
            if not part:
                continue
            if "-" in part:
                a, b = (int(x) for x in part.split("-", 1))
                if b < a:
                    raise ValueError
                seeds.extend(range(a, b + 1))
            else:
                seeds.append(int(part))
    except ValueError:
        raise InputError(f"--seeds: expected numbers and ranges like '1-20' or '1,4,7', got {text!r}") from None
    if not seeds:
        raise InputError(f"--seeds: expected at least one seed, got {text!r}")
    return seeds


def job_config(job: Job) -> MsotqConfig:
    """The job's config with its scenario set through validation, so the scenario's presets apply."""
    cfg = MsotqConfig.model_validate(yaml.safe_load(job.config_yaml))
    return with_overrides(cfg, {"sim": {"world": {"scenario": job.scenario}}})


def run_job(job: Job) -> dict:
    """One run; returns its summary (never raises: a failed run is a failed row).

    A failed row names the error, and its run folder keeps the whole traceback in `error.txt`
    beside whatever the run wrote before it failed."""
    try:
        cfg = job_config(job)
        res = run_mission(cfg, job.seed, job.duration_s, job.out_dir, progress=False)
        return {"scenario": job.scenario, "seed": job.seed, "out_dir": job.out_dir, **summarise(res.report)}
    except Exception as e:  # noqa: BLE001 - one failed run must not stop the sweep
        row = {"scenario": job.scenario, "seed": job.seed, "out_dir": job.out_dir, "error": f"{type(e).__name__}: {e}"}
        try:
            out = Path(job.out_dir)
            out.mkdir(parents=True, exist_ok=True)
            (out / "error.txt").write_text(traceback.format_exc())
            row["traceback_file"] = str(out / "error.txt")
        except OSError as write_error:
            row["traceback_file"] = f"not written: {write_error}"
        return row


def summarise(report: dict) -> dict:
    tr = report.get("tracking", {})
    sf = report.get("safety", {})
    return {
        "duration_s": report.get("duration_s"),
        "tracked_fraction": tr.get("tracked_fraction"),  # within tracking.tolerance_m (0.5 m by default)
        "tracked_fraction_loose": tr.get("tracked_fraction_loose"),
        "identity_switches": tr.get("identity_switches"),
        "identity_switch_ticks": tr.get("identity_switch_ticks"),
        "longest_tracked_s": tr.get("longest_tracked_s"),
        "losses": tr.get("losses"),
        "median_reacquire_s": tr.get("median_reacquire_s"),
        "reacquire_s": tr.get("reacquire_s"),  # None in a report without it
        "mean_following_distance_m": tr.get("mean_following_distance_m"),
        "collisions": sf.get("collisions"),  # with walls and blocks, checked every physics tick
        "people_collisions": sf.get("people_collisions"),
        "actor_collisions": sf.get("actor_collisions"),
        "falls": sf.get("falls"),  # ground truth
        "controller_falls": sf.get("controller_falls"),
        "min_clearance_static_m": sf.get("min_clearance_static_m"),
        "min_clearance_people_m": sf.get("min_clearance_people_m"),
        "target_contacts": sf.get("target_contacts"),
        "target_yielded_s": sf.get("target_yielded_s"),
        "ape_rmse_m": report.get("slam_ape_m", {}).get("rmse"),
        "stack_compute_s_per_sim_s": report.get("compute_s_per_sim_s", {}).get("stack_total"),
        "stack_cpu_s_per_sim_s": report.get("compute_cpu_s_per_sim_s", {}).get("stack_total"),
    }


def success(row: dict, min_tracked_fraction: float = 0.9) -> bool:
    return ("error" not in row and row.get("falls") == 0 and row.get("collisions") == 0
            and not row.get("people_collisions") and not row.get("identity_switches")
            and (row.get("tracked_fraction") or 0.0) >= min_tracked_fraction)


def run_sweep(jobs: list, workers: int = 2, ray_address: str | None = None, fn=run_job) -> list[dict]:
    """Run `fn(job)` for every job, in order of `jobs`; `fn` must be importable (picklable)."""
    if ray_address:
        return _run_ray(jobs, ray_address, fn)
    if workers <= 1:
        return [fn(j) for j in jobs]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(fn, jobs))


def _run_ray(jobs: list, address: str, fn) -> list[dict]:
    try:
        import ray
    except ImportError as e:
        raise InputError("--ray-address: Ray is not installed; install the extra: pip install 'msotq[ray]'") from e
    started = not ray.is_initialized()
    if started:
        ray.init(address=None if address == "local" else address, include_dashboard=False,
                 ignore_reinit_error=True, log_to_driver=False)
    try:
        remote = ray.remote(fn)
        return ray.get([remote.remote(j) for j in jobs])
    finally:
        if started:
            ray.shutdown()


def aggregate(rows: list[dict]) -> dict:
    ok = [r for r in rows if "error" not in r]

    def med(key: str) -> float:
        vals = [r[key] for r in ok if r.get(key) is not None and np.isfinite(r[key])]
        return float(np.median(vals)) if vals else float("nan")

    # Pooled over every reacquisition of the sweep; unknown if any run's report lacks the list.
    lists = [r.get("reacquire_s") for r in ok]
    known = all(xs is not None for xs in lists)
    pooled = [x for xs in lists for x in xs] if known else []
    return {
        "runs": len(rows),
        "failed_runs": len(rows) - len(ok),
        "success_rate": float(np.mean([success(r) for r in rows])) if rows else float("nan"),
        "runs_without_collision": int(sum(r.get("collisions") == 0 for r in ok)),
        "runs_without_fall": int(sum(r.get("falls") == 0 for r in ok)),
        "runs_without_identity_switch": int(sum(r.get("identity_switches") == 0 for r in ok)),
        **{f"median_{k}": med(k) for k in ("tracked_fraction", "tracked_fraction_loose", "longest_tracked_s",
                                           "median_reacquire_s",
                                           "mean_following_distance_m", "ape_rmse_m", "stack_compute_s_per_sim_s",
                                           "stack_cpu_s_per_sim_s")},
        "reacquisitions": len(pooled) if known else None,
        "pooled_median_reacquire_s": float(np.median(pooled)) if pooled else float("nan"),
    }


def markdown(rows: list[dict], agg: dict) -> str:
    head = ["scenario", "seed", "tracked (0.5 m) %", "tracked (1 m) %", "identity switches", "collisions", "falls",
            "longest [s]", "losses", "reacquire [s]", "distance [m]", "target contacts", "target waited [s]",
            "least clearance static / people [m]", "APE RMSE [m]", "stack CPU [s/s]"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def f(v, fmt="{:.2f}"):
        return "–" if v is None or (isinstance(v, float) and not np.isfinite(v)) else fmt.format(v)

    for r in rows:
        if "error" in r:
            lines.append(f"| {r['scenario']} | {r['seed']} | failed: {r['error']} |" + " |" * (len(head) - 3))
            continue
        loose = r.get("tracked_fraction_loose")
        lines.append(f"| {r['scenario']} | {r['seed']} | {f(100 * r['tracked_fraction'], '{:.0f}')} | "
                     f"{f(100 * loose if loose is not None else None, '{:.0f}')} | {_switches_cell(r)} | "
                     f"{_collisions_cell(r)} | {_falls_cell(r)} | "
                     f"{f(r['longest_tracked_s'], '{:.1f}')} | {r['losses']} | {f(r['median_reacquire_s'], '{:.1f}')} | "
                     f"{f(r['mean_following_distance_m'])} | "
                     f"{f(r.get('target_contacts'), '{}')} | {f(r.get('target_yielded_s'), '{:.1f}')} | "
                     f"{f(r.get('min_clearance_static_m'))} / {f(r.get('min_clearance_people_m'))} | "
                     f"{f(r['ape_rmse_m'], '{:.3f}')} | {f(r.get('stack_cpu_s_per_sim_s'))} |")
    lines += ["", "| aggregate | value |", "|---|---|"] + [f"| {k} | {f(v) if isinstance(v, float) else v} |"
                                                          for k, v in agg.items()]
    return "\n".join(lines)


def _switches_cell(r: dict) -> str:
    n, ticks = r.get("identity_switches"), r.get("identity_switch_ticks")
    return "–" if n is None else f"{n}" + (f" ({ticks} ticks)" if n else "")


def _collisions_cell(r: dict) -> str:
    """With walls and blocks, and with actors where there were any: "0 (+ pedestrian 1)"."""
    actors = [f"{k} {v}" for k, v in (r.get("actor_collisions") or {}).items() if v]
    return f"{r.get('collisions')}" + (f" (+ {', '.join(actors)})" if actors else "")


def _falls_cell(r: dict) -> str:
    """Ground truth's count, and the controller's where it differs."""
    n, own = r.get("falls"), r.get("controller_falls")
    return f"{n}" + (f" (controller {own})" if own is not None and own != n else "")


def merge_sweeps(dirs: list[Path]) -> list[dict]:
    """The runs of several sweeps' `sweep.json` folders as one table, sorted by scenario and seed.
    Raises on the same scenario and seed twice, since it is unclear which run would count."""
    rows: list[dict] = []
    for d in dirs:
        path = Path(d) / "sweep.json"
        try:
            runs = json.loads(path.read_text())["runs"]
        except OSError as e:
            raise DataError(f"{path}: cannot read it ({e.strerror}); expected the sweep.json of `msotq bench track`") from e
        except (ValueError, KeyError, TypeError) as e:
            raise DataError(f"{path}: field 'runs': expected a JSON object with a list of runs") from e
        if not isinstance(runs, list) or not all(isinstance(r, dict) and "scenario" in r and "seed" in r for r in runs):
            raise DataError(f"{path}: field 'runs': expected a list of runs, each with 'scenario' and 'seed'")
        rows += runs
    seen: set[tuple[str, int]] = set()
    for r in rows:
        key = (str(r["scenario"]), int(r["seed"]))
        if key in seen:
            raise DataError(f"scenario {key[0]!r} seed {key[1]}: in more than one of {[str(d) for d in dirs]}")
        seen.add(key)
    return sorted(rows, key=lambda r: (str(r["scenario"]), int(r["seed"])))


def write_sweep(out_dir: Path, rows: list[dict], agg: dict) -> None:
    (out_dir / "sweep.json").write_text(json.dumps({"aggregate": agg, "runs": rows}, indent=1, default=str))
    (out_dir / "sweep.md").write_text(markdown(rows, agg) + "\n")
