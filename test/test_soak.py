"""The soak benchmark (``maptr-soak``): a short run reports RSS samples and a verdict.

A real run of 20 s: the camera driver and the mapper in their own processes, on the suite's
isolated graph. What the node's memory does in 20 s says nothing about the bound, so only
the report's form is checked, not its figures.
"""

from __future__ import annotations

import re
import subprocess
import sys

from maptr_ros.bench.soak import Sample, growth_window, trend_growth_mib


def sample(t_s: float, rss: float = 500.0) -> Sample:
    return Sample(t_s, rss, tracks=1, ids_issued=1, local_map_elements=1, processed=1)


def test_growth_is_measured_over_the_last_20_minutes_or_two_thirds_of_the_run():
    long_run = [sample(t) for t in range(0, 1801, 10)]
    window = growth_window(long_run, 1800.0)
    assert (window[0].t_s, window[-1].t_s, len(window)) == (600, 1800, 121)
    short_run = [sample(t) for t in range(0, 181, 10)]
    window = growth_window(short_run, 180.0)
    assert (window[0].t_s, window[-1].t_s) == (60, 180)


def test_the_growth_is_the_trend_not_the_swing_of_the_last_sample():
    # 1 MiB a minute over 20 minutes, the samples swinging by +-4 MiB about it
    window = [
        sample(t, 600 + t / 60 + (4 if i % 2 else -4)) for i, t in enumerate(range(0, 1201, 10))
    ]
    assert abs(trend_growth_mib(window) - 20.0) < 0.5
    assert abs(trend_growth_mib([sample(t, 600.0) for t in range(0, 100, 10)])) < 1e-9
    assert trend_growth_mib(window[:1]) == 0.0


def test_a_short_soak_reports_rss_samples_and_a_verdict(tmp_path):
    command = [sys.executable, "-m", "maptr_ros.bench.soak", "--minutes", str(20 / 60)]
    command += ["--interval", "5", "--log-dir", str(tmp_path)]
    run = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert run.returncode in (0, 1), run.stderr  # 1: the bound failed, still a report
    out = run.stdout
    rows = re.findall(r"^\s+(\d+)\s+(\d+\.\d)(\s+-?\d+){4}$", out, re.M)
    assert len(rows) >= 4, out
    assert all(float(rss) > 0 for _, rss, *_ in rows)
    assert re.search(r"^CPU: .+", out, re.M)
    assert re.search(r"^growth: [+-]\d+\.\d MiB over the last", out, re.M)
    assert re.search(r"^verdict: (PASS|FAIL) \(growth", out, re.M)
    assert "Traceback" not in (tmp_path / "mapper.log").read_text()
