"""Grammar FSM speed: mask + step for a batch of prefixes, per decoding step, and the ratio of the
vectorised batch against stepping the same prefixes one at a time (measured side by side).

    python benchmarks/bench_fsm.py [--batch 256] [--grammar roofs|flat]
"""
from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--grammar", default="roofs", help="grammar preset: roofs (arcpro-grammar/2) or flat (/1)")
    args = ap.parse_args()
    from arcpro_geo.dsl import GrammarFSM
    from arcpro_geo.dsl.grammar import grammar_preset

    GRAMMAR = grammar_preset(args.grammar)
    fsm = GrammarFSM(GRAMMAR)
    walks = fsm.random_walk(np.random.default_rng(0), args.batch)
    T = max(len(w) for w in walks)
    toks = np.array([w + [GRAMMAR.pad] * (T - len(w)) for w in walks])

    def batched() -> float:
        s = fsm.initial(args.batch)
        t0 = time.perf_counter()
        for t in range(T):
            fsm.mask(s)
            s = fsm.step(s, toks[:, t])
        return (time.perf_counter() - t0) / T

    def one_by_one() -> float:
        states = [fsm.initial(1) for _ in range(args.batch)]
        t0 = time.perf_counter()
        for t in range(T):
            for b in range(args.batch):
                fsm.mask(states[b])
                states[b] = fsm.step(states[b], toks[b:b + 1, t])
        return (time.perf_counter() - t0) / T

    b = min(batched() for _ in range(args.repeats))
    o = min(one_by_one() for _ in range(1))
    print(f"grammar FSM {GRAMMAR.version}, {args.batch} prefixes, {T} steps (vocabulary {GRAMMAR.vocab_size})")
    print(f"  batched mask + step : {b * 1e3:8.3f} ms per step")
    print(f"  one prefix at a time: {o * 1e3:8.3f} ms per step")
    print(f"  ratio               : {o / b:8.1f}x")


if __name__ == "__main__":
    main()
