"""The test suite's time at two commits: each run's total, and the tests both hold (same node id,
passed in both), so that a suite that grew still compares like with like.

    git worktree add /tmp/before REV && (cd /tmp/before && make venv build)
    (cd /tmp/before && .venv/bin/python -m pytest -q --junitxml=/tmp/before.xml)
    .venv/bin/python -m pytest -q --junitxml=/tmp/after.xml
    .venv/bin/python -m bench.test_times /tmp/before.xml /tmp/after.xml   # bench/results/test_times.json

Run the two one after the other on an otherwise idle machine: pytest's times are wall times.
"""

from __future__ import annotations

import argparse
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

from bench._common import markdown_table, save_results


def read_junit(path: Path) -> dict[str, tuple[float, bool]]:
    """Per test case (classname::name): its time in s and whether it passed."""
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as e:
        print(f"{path}: cannot read it as a JUnit XML file (pytest --junitxml): {e}", file=sys.stderr)
        sys.exit(2)
    cases = {}
    for tc in root.iter("testcase"):
        failed = any(tc.find(k) is not None for k in ("failure", "error", "skipped"))
        cases[f'{tc.get("classname")}::{tc.get("name")}'] = (float(tc.get("time", 0.0)), not failed)
    if not cases:
        print(f"{path}: no testcase elements (expected pytest --junitxml output)", file=sys.stderr)
        sys.exit(2)
    return cases


def compare(before: dict[str, tuple[float, bool]], after: dict[str, tuple[float, bool]]) -> dict:
    common = [k for k in before if k in after and before[k][1] and after[k][1]]
    t_before, t_after = (sum(d[k][0] for k in common) for d in (before, after))
    return {
        "before": {"tests": len(before), "passed": sum(p for _, p in before.values()),
                   "time_s": sum(t for t, _ in before.values())},
        "after": {"tests": len(after), "passed": sum(p for _, p in after.values()),
                  "time_s": sum(t for t, _ in after.values())},
        "common": {"tests": len(common), "before_s": t_before, "after_s": t_after,
                   "after_over_before": t_after / t_before if t_before > 0 else float("nan")},
        "largest_changes": sorted(([k, before[k][0], after[k][0]] for k in common),
                                  key=lambda r: abs(r[1] - r[2]), reverse=True)[:10],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("before", type=Path, help="pytest --junitxml file of the earlier commit")
    ap.add_argument("after", type=Path, help="the same of the later commit")
    ap.add_argument("--name", default="test_times", help="results file name under bench/results")
    args = ap.parse_args()
    r = compare(read_junit(args.before), read_junit(args.after))
    b, a, c = r["before"], r["after"], r["common"]
    print(markdown_table(["suite", "tests", "passed", "time s"],
                         [["before", b["tests"], b["passed"], f'{b["time_s"]:.0f}'],
                          ["after", a["tests"], a["passed"], f'{a["time_s"]:.0f}'],
                          [f'tests in both ({c["tests"]})', "", "",
                           f'{c["before_s"]:.0f} -> {c["after_s"]:.0f} ({c["after_over_before"]:.2f}x)']]))
    print()
    print(markdown_table(["test (largest changes)", "before s", "after s"],
                         [[k, f"{tb:.1f}", f"{ta:.1f}"] for k, tb, ta in r["largest_changes"]]))
    print("saved", save_results(args.name, {**r, "before_file": str(args.before), "after_file": str(args.after)}))


if __name__ == "__main__":
    main()
