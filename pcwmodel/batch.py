"""Run many closed-loop simulations in parallel on the local cores, with a progress bar."""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field

from .robot import Robot
from .simulate import SimulationResult, simulate


@dataclass
class Job:
    """One simulation: ``simulate(scenario, controller, robot, **options)``; ``tag`` identifies it."""

    scenario: str
    controller: str
    robot: Robot | None = None
    options: dict = field(default_factory=dict)
    tag: object = None


def _run(job: Job) -> SimulationResult:
    return simulate(job.scenario, job.controller, job.robot, **job.options)


def default_workers() -> int:
    return max(1, min(os.cpu_count() or 1, 8))


def run_jobs(jobs: list[Job], workers: int | None = None, progress: bool = True, desc: str = "simulations"):
    """Results in the order of ``jobs``. ``workers`` = 1 runs in this process (no pickling)."""
    workers = default_workers() if workers is None else max(1, int(workers))
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(jobs), desc=desc, unit="run")
    results: list[SimulationResult | None] = [None] * len(jobs)
    try:
        if workers == 1 or len(jobs) == 1:
            for i, job in enumerate(jobs):
                results[i] = _run(job)
                if bar:
                    bar.update()
        else:
            with ProcessPoolExecutor(max_workers=min(workers, len(jobs))) as pool:
                futures = {pool.submit(_run, job): i for i, job in enumerate(jobs)}
                for fut in as_completed(futures):
                    results[futures[fut]] = fut.result()
                    if bar:
                        bar.update()
    finally:
        if bar:
            bar.close()
    return results
