"""The benchmark scripts: each starts and parses its command line (so ``--help`` answers) before it
measures anything. A benchmark that no longer imports, or that runs in full whatever it is asked,
fails here rather than when someone next measures with it."""
import subprocess
import sys

import pytest

from conftest import REPO

SCRIPTS = sorted(p.name for p in (REPO / "benchmarks").glob("bench_*.py"))


def test_every_benchmark_is_here():
    assert len(SCRIPTS) >= 10 and "bench_manoeuvre.py" in SCRIPTS and "bench_realtime.py" in SCRIPTS


@pytest.mark.parametrize("script", SCRIPTS)
def test_a_benchmark_parses_its_command_line_before_it_measures(script):
    # argparse's refusal: its usage line and the error, exit 2, and nothing measured or printed
    run = [sys.executable, str(REPO / "benchmarks" / script), "--no-such-option"]
    refused = subprocess.run(run, capture_output=True, text=True, cwd=REPO, timeout=120)
    assert refused.returncode == 2, refused.stderr
    assert refused.stderr.startswith("usage: " + script)
    assert "unrecognized arguments: --no-such-option" in refused.stderr
    assert refused.stdout == ""
