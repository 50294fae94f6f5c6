"""bench.test_times: the tests both runs passed are compared, like with like; a bad file exits 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from bench.test_times import compare, read_junit

JUNIT = """<?xml version="1.0" encoding="utf-8"?><testsuites><testsuite name="pytest">{}</testsuite></testsuites>"""


def _write(path: Path, cases: list[tuple[str, float, str]]) -> Path:
    body = "".join(f'<testcase classname="tests.t" name="{n}" time="{t}">{extra}</testcase>' for n, t, extra in cases)
    path.write_text(JUNIT.format(body))
    return path


def test_only_tests_passed_in_both_runs_are_compared(tmp_path: Path) -> None:
    before = read_junit(_write(tmp_path / "b.xml", [("a", 10.0, ""), ("b", 4.0, ""), ("gone", 7.0, ""),
                                                    ("broke", 3.0, "")]))
    after = read_junit(_write(tmp_path / "a.xml", [("a", 5.0, ""), ("b", 4.0, ""), ("new", 9.0, ""),
                                                   ("broke", 1.0, '<failure message="x"/>')]))
    r = compare(before, after)
    assert r["common"]["tests"] == 2  # a and b: "broke" failed after, "gone" and "new" are in one run only
    assert r["common"]["before_s"] == pytest.approx(14.0) and r["common"]["after_s"] == pytest.approx(9.0)
    assert r["common"]["after_over_before"] == pytest.approx(9.0 / 14.0)
    assert r["after"]["tests"] == 4 and r["after"]["passed"] == 3
    assert r["largest_changes"][0][0] == "tests.t::a"


def test_a_file_that_is_not_junit_exits_2_naming_it(tmp_path: Path) -> None:
    bad = tmp_path / "bad.xml"
    bad.write_text("not xml")
    good = _write(tmp_path / "good.xml", [("a", 1.0, "")])
    p = subprocess.run([sys.executable, "-m", "bench.test_times", str(bad), str(good), "--name", "unused"],
                       capture_output=True, text=True, cwd=Path(__file__).parents[1], check=False)
    assert p.returncode == 2
    assert "bad.xml" in p.stderr and "JUnit" in p.stderr
