"""Helpers shared by the benchmark scripts: medians after a warm-up call, and the command line."""
import argparse
import statistics
import time


def no_options(doc: str) -> None:
    """The command line of a benchmark that takes no options: ``--help`` prints ``doc`` and exits,
    and any argument is refused (exit 2), before anything is measured."""
    argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter).parse_args()


def median_ms(fn, repeats: int = 30) -> float:
    """Median wall time of ``fn()`` in ms over ``repeats`` calls, after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)
