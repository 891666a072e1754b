"""Independent trials identified in parallel processes (``propid identify --jobs N``).

Each trial of a stream is identified from its own samples alone (a fresh segmenter per
trial, core/stream/trials.py splits them), so a pool of worker processes gives exactly the
serial answers; results come back in trial order.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Iterable, Sequence
from typing import Generic, TypeVar

from propid.core.errors import ConfigError

T = TypeVar("T")
R = TypeVar("R")


class _Job(Generic[T, R]):
    """The function and the trials a worker process holds; set once per worker."""

    fn: Callable[[T], R] | None = None
    trials: Sequence[T] = ()

    @classmethod
    def hold(cls, fn: Callable[[T], R], trials: Sequence[T]) -> None:
        cls.fn, cls.trials = fn, trials

    @classmethod
    def run(cls, index: int) -> R:
        assert cls.fn is not None
        return cls.fn(cls.trials[index])


def map_trials(fn: Callable[[T], R], trials: Iterable[T], jobs: int = 1) -> list[R]:
    """``[fn(t) for t in trials]`` computed by up to ``jobs`` worker processes.

    Parameters
    ----------
    fn
        The per-trial computation; picklable (a module-level function, or a
        ``functools.partial`` of one) unless the platform forks.
    trials
        The trials (each e.g. a list of samples); consumed lazily when ``jobs`` is 1.
    jobs
        Worker processes (>= 1); 1 computes in this process. Where the platform forks, the
        workers inherit the trials instead of receiving them pickled.

    Returns
    -------
    list
        ``fn``'s results in trial order.
    """
    if not isinstance(jobs, int) or isinstance(jobs, bool) or jobs < 1:
        raise ConfigError("identify.jobs", "an integer >= 1", jobs)
    if jobs == 1:
        return [fn(t) for t in trials]
    held = list(trials)
    if len(held) <= 1:
        return [fn(t) for t in held]
    methods = multiprocessing.get_all_start_methods()
    ctx = multiprocessing.get_context("fork" if "fork" in methods else None)
    with ctx.Pool(min(jobs, len(held)), initializer=_Job.hold, initargs=(fn, held)) as pool:
        return pool.map(_Job.run, range(len(held)), chunksize=1)
