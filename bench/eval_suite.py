"""The evaluation suite's tables from its runs, with the machine's facts, into bench/results/.

    OMP_NUM_THREADS=1 .venv/bin/msotq bench track --suite eval --workers 2 --out OUT
    .venv/bin/python -m bench.eval_suite OUT                       # bench/results/eval_suite.json
    .venv/bin/python -m bench.eval_suite --from-json bench/results/eval_suite.json

Several folders (a suite run in parts, each a `msotq bench track` output with sweep.json) make
one table; each run is checked against its case's bars (`msotq.app.eval_suite`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from bench._common import save_results
from msotq.app.eval_suite import get_suite, suite_markdown, suite_summary
from msotq.app.scenario_sweep import merge_sweeps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweeps", type=Path, nargs="*", help="folders of `msotq bench track --suite` runs")
    ap.add_argument("--suite", default="eval")
    ap.add_argument("--name", default="eval_suite", help="results file name")
    ap.add_argument("--from-json", type=Path, default=None, help="print the tables of a saved results JSON")
    args = ap.parse_args()
    suite = get_suite(args.suite)
    if args.from_json:
        rows = json.loads(args.from_json.read_text())["results"]["runs"]
    else:
        rows = merge_sweeps(args.sweeps)
        timing = {f"{r['scenario']}_seed{r['seed']}": _timing(r, args.sweeps) for r in rows}
        path = save_results(args.name, {"suite": suite.name, "cases": suite_summary(suite, rows), "runs": rows,
                                        "timing": timing})
        print(f"saved {path}")
    print(suite_markdown(suite, rows))


def _timing(row: dict, sweeps: list[Path]) -> dict | None:
    """A run's wall time and real-time factor, from its report.json while the folder is still there
    (as written, or by its name under one of the sweep folders)."""
    run = Path(row.get("out_dir", ""))
    for folder in [run] + [d / run.name for d in sweeps]:
        try:
            report = json.loads((folder / "report.json").read_text())
        except (OSError, ValueError):
            continue
        return {"wall_s": report.get("wall_s"), "real_time_factor": report.get("real_time_factor")}
    return None


if __name__ == "__main__":
    main()
