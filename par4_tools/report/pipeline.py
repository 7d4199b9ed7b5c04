"""The report's work while the runs that feed it are still going (`par4 experiment`).

Once a core is free of runs (`release`: the last runs are going and no run waits for a slot), each
ended run's bag is analysed and a case's figures are drawn as soon as its bags are analysed, on
worker processes at idle priority, beside the runs still going. Started earlier, while every core
had a run, the work only slowed the runs: `make run`'s nine runs took 60.8 s against 54.6 s and
the whole gained 0.4 s. Once the last run has ended only what is left of this, the last bag's
analysis, its case's figures and the text remain. The output is what `par4 report` writes from
the same bags (test_experiment_jobs holds the two byte for byte): the same analyse_bag and
draw_figure, and write_report takes a figure drawn early only for the very group of runs it would
have drawn it from.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
import threading
from collections.abc import Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, wait
from pathlib import Path

from ..parallel import default_jobs
from .compute import analyse_bag
from .model import Drawn, RunMetrics, by_case
from .plots import FIGURES, draw_figure
from .tables import write_report


def _idle_priority() -> None:
    """A worker's priority: SCHED_IDLE (runs only on a CPU nothing else wants), else nice 19."""
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (OSError, AttributeError):
        try:
            os.nice(19)
        except OSError:
            pass


class ReportPipeline:
    """report = ReportPipeline(out, {case: [bag, ...]}); report.bag_done(bag) as each run ends (from
    any thread); report.release() once a core is free of runs (before it, ended bags wait);
    report.finish() -> report.md's path once every bag is done; close() on any exit."""

    def __init__(self, out: Path, cases: Mapping[str, Sequence[Path]], jobs: int | None = None) -> None:
        self.out = Path(out)
        self.cases = {case: [Path(b) for b in bags] for case, bags in cases.items()}
        self.bags = [b for bags in self.cases.values() for b in bags]
        self.analyses: dict[Path, Future[RunMetrics]] = {}
        self.figures: dict[str, list[tuple[tuple[str, str], tuple[Path, ...], Future[Path]]]] = {}
        ctx = multiprocessing.get_context("spawn")  # see parallel.py: the caller may hold a ROS context
        # Runs side by side end on threads of their own, analyses on the pool's (re-entrant: a
        # done callback runs at once, under the lock, where its future is done already).
        self.lock = threading.RLock()
        self.held: list[Path] | None = []  # ended bags not yet handed to the workers (None: released)
        self.pool = ProcessPoolExecutor(max_workers=max(1, jobs or default_jobs()), mp_context=ctx,
                                        initializer=_idle_priority)

    def bag_done(self, bag: Path) -> None:
        """A run has ended well: analyse its bag, and draw any case whose bags are all analysed."""
        with self.lock:
            if self.held is not None:
                self.held.append(Path(bag))
                return
            self._analyse(Path(bag))

    def release(self) -> None:
        """A core is free of runs: hand the ended bags over, and every later one as it ends."""
        with self.lock:
            held, self.held = self.held or [], None
            for bag in held:
                self._analyse(bag)

    def _analyse(self, bag: Path) -> None:
        future = self.pool.submit(analyse_bag, bag)
        self.analyses[bag] = future
        future.add_done_callback(self._analysed)  # a case's figures start as its last bag is read

    def _analysed(self, _: Future) -> None:
        with self.lock:
            try:
                self._draw_ready()
            except RuntimeError:  # the pool is shut down (close() on the way out): nothing to draw
                pass

    def _draw_ready(self, final: bool = False) -> None:
        """Under the lock; never blocks (`final`: every analysis is done, raise a failed one)."""
        for case, bags in self.cases.items():
            futures = [self.analyses.get(b) for b in bags]
            ready = all(f is not None and f.done() and (final or f.exception() is None) for f in futures)
            if case in self.figures or not ready:  # a failed analysis is raised by finish()
                continue
            runs = [f.result() for f in futures if f is not None]
            jobs = []
            for name, group in by_case(runs).items():
                paths = tuple(r.path for r in group)
                for kind in FIGURES:
                    future = self.pool.submit(draw_figure, (name, group, self.out / "figures", kind))
                    jobs.append(((name, kind), paths, future))
            self.figures[case] = jobs

    def finish(self) -> Path:
        """Every bag's analysis, in the bags' order, then the figures left and the report."""
        self.release()
        missing = [b for b in self.bags if b not in self.analyses]
        if missing:
            raise RuntimeError(f"report pipeline: no run ended for {', '.join(map(str, missing))}")
        # Waited for outside the lock: the pool's thread takes it in _analysed before it can hand
        # over the next result.
        wait(list(self.analyses.values()))
        with self.lock:
            self._draw_ready(final=True)
        runs = []
        for i, bag in enumerate(self.bags, 1):
            runs.append(self.analyses[bag].result())
            print(f"[report] {i}/{len(self.bags)} {bag}", file=sys.stderr, flush=True)
        drawn: Drawn = {key: (paths, future.result()) for jobs in self.figures.values()
                        for key, paths, future in jobs}
        return write_report(runs, self.out, drawn=drawn)

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)
