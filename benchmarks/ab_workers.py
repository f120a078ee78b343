"""Side-by-side comparisons of two checkouts: one worker process per interpreter, taking turns.

This machine's speed drifts by a quarter between identical runs minutes apart, so the A/B scripts
(``bench_fit_ab.py``, ``bench_export_ab.py``) start one worker per checkout (``--python
LABEL=PATH``: another checkout's virtual environment) and hand them the same jobs in turn, the
order of the pair alternating, so that both see the same machine. A worker is the script itself
run with ``--worker ARG``: it prints ``{"ready": true}``, then answers each line on its stdin with
one JSON line.
"""
from __future__ import annotations

import json
import subprocess
from typing import Callable


def start_workers(pythons: list[tuple[str, str]], script: str, worker_arg: str, cwd) -> list[tuple[str, subprocess.Popen]]:
    """``(label, process)`` of ``script --worker worker_arg`` under each ``(label, interpreter)``."""
    workers = []
    for label, python in pythons:
        p = subprocess.Popen([python, script, "--worker", worker_arg], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True, cwd=cwd)
        if json.loads(p.stdout.readline()).get("ready") is not True:
            raise SystemExit(f"the {label} worker did not start")
        workers.append((label, p))
    return workers


def take_turns(workers, jobs: int, rounds: int, line: Callable[[str, int, int], str]) -> dict[str, list[dict]]:
    """Each worker's answers (with their ``round``) to ``line(label, job, round)`` for every job of
    every round, the workers taking turns job by job, the order alternating; the workers are
    stopped at the end."""
    rows = {label: [] for label, _ in workers}
    try:
        for r in range(rounds):
            for i in range(jobs):
                for label, p in (workers if (i + r) % 2 == 0 else workers[::-1]):
                    p.stdin.write(line(label, i, r) + "\n")
                    p.stdin.flush()
                    rows[label].append(json.loads(p.stdout.readline()) | {"round": r})
    finally:
        for _, p in workers:
            p.stdin.close()
            p.wait()
    return rows
