"""Where a campaign's runs execute: here, over local worker processes (`--workers N`), or over
an existing Dask cluster (`--engine dask --scheduler ADDR`, the optional `cluster` extra).

Every engine runs the same function on the same inputs (`run_chunk`: a campaign and a chunk of
run seeds) and the results come back sorted by seed, so a run's result, its hash included, does
not depend on the engine or the worker that ran it. Runs go out in chunks so that each worker
plans a campaign's first plan once and keeps its memoised re-plans across the runs of a chunk.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from qlacs_kernel.errors import ConfigError

ENGINES = ("local", "dask")
#: Runs per Dask task: small enough to spread over many workers, large enough that a task is
#: not mostly the scheduler's overhead and the worker's first plan.
DASK_CHUNK = 25
CONNECT_TIMEOUT_S = 10  # seconds to reach the scheduler
PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def check(engine: str, scheduler: str | None) -> None:
    """Refuse a bad engine choice before anything runs (one line, naming the problem)."""
    if engine not in ENGINES:
        raise ConfigError(f"--engine {engine!r}: use one of {', '.join(ENGINES)}")
    if engine == "dask" and not scheduler:
        raise ConfigError("--engine dask needs --scheduler ADDRESS (e.g. tcp://host:8786), the "
                          "scheduler of a running Dask cluster")
    if engine != "dask" and scheduler:
        raise ConfigError("--scheduler is for --engine dask")


def local(fn: Callable[[Any, list[int]], list], c: Any, seeds: list[int],
          workers: int) -> Iterator:
    """In this process (one worker) or over `workers` processes, started fresh (spawn: never
    fork a process that may hold Zenoh)."""
    workers = max(1, min(workers, len(seeds)))
    if workers == 1:
        for s in seeds:
            yield from fn(c, [s])
        return
    chunks = [seeds[i::workers] for i in range(workers)]
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_die_with,
                             initargs=(os.getpid(),)) as pool:
        results = [r for rs in pool.map(fn, [c] * workers, chunks) for r in rs]
    yield from sorted(results, key=lambda r: r.seed)


def _die_with(parent: int) -> None:
    """A worker ends with the campaign that started it, however that ends: killed or sent
    SIGTERM, the campaign's process runs no clean-up, and its workers went on with their
    chunks, hundreds of runs, parented to init. Linux's parent-death signal (prctl
    PR_SET_PDEATHSIG); elsewhere nothing is set."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:  # it went before the signal was set
        os._exit(1)


def dask(fn: Callable[[Any, list[int]], list], c: Any, seeds: list[int],
         scheduler: str) -> Iterator:
    """Over the Dask cluster whose scheduler is at `scheduler`: one task per chunk of seeds,
    gathered as they finish and handed back in seed order. The workers must have this
    package installed (the same version: the hashes are the code's)."""
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ConfigError("--engine dask needs Dask's distributed package: pip install "
                          "'qlacs-fleet[cluster]'") from None
    try:
        client = Client(scheduler, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
    except (OSError, TimeoutError) as err:
        raise ConfigError(f"--scheduler {scheduler}: no Dask scheduler reached "
                          f"({type(err).__name__}: {err})") from None
    chunks = [seeds[i:i + DASK_CHUNK] for i in range(0, len(seeds), DASK_CHUNK)]
    with client:
        futures = client.map(fn, [c] * len(chunks), chunks, pure=False)
        done = as_completed(futures, loop=client.loop, with_results=True)
        results = [r for _, rs in done for r in rs]
    yield from sorted(results, key=lambda r: r.seed)
