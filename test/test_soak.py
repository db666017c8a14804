"""The soak benchmark (``maptr-soak``): a short run reports RSS samples and a verdict.

A real run of 20 s: the camera driver and the mapper in their own processes, on the suite's
isolated graph. What the node's memory does in 20 s says nothing about the bound, so only
the report's form is checked, not its figures.
"""

from __future__ import annotations

import re
import subprocess
import sys

from maptr_ros.bench.soak import Sample, growth_window


def sample(t_s: float, rss: float = 500.0) -> Sample:
    return Sample(t_s, rss, tracks=1, local_map_elements=1, processed=1)


def test_growth_is_measured_over_the_last_20_minutes_or_two_thirds_of_the_run():
    long_run = [sample(t) for t in range(0, 1801, 10)]
    first, last = growth_window(long_run, 1800.0)
    assert (first.t_s, last.t_s) == (600, 1800)
    short_run = [sample(t) for t in range(0, 181, 10)]
    first, last = growth_window(short_run, 180.0)
    assert (first.t_s, last.t_s) == (60, 180)


def test_a_short_soak_reports_rss_samples_and_a_verdict(tmp_path):
    command = [sys.executable, "-m", "maptr_ros.bench.soak", "--minutes", str(20 / 60)]
    command += ["--interval", "5", "--log-dir", str(tmp_path)]
    run = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert run.returncode in (0, 1), run.stderr  # 1: the bound failed, still a report
    out = run.stdout
    rows = re.findall(r"^\s+(\d+)\s+(\d+\.\d)\s+(-?\d+)\s+(-?\d+)\s+(-?\d+)$", out, re.M)
    assert len(rows) >= 4, out
    assert all(float(rss) > 0 for _, rss, *_ in rows)
    assert re.search(r"^CPU: .+", out, re.M)
    assert re.search(r"^growth: [+-]\d+\.\d MiB over the last", out, re.M)
    assert re.search(r"^verdict: (PASS|FAIL) \(growth", out, re.M)
    assert "Traceback" not in (tmp_path / "mapper.log").read_text()
