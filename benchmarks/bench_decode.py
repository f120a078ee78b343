"""Decoding speed: buildings/s with and without the KV cache, measured side by side, and encoder
ms/building, on synthetic buildings.

    .venv/bin/python benchmarks/bench_decode.py [--model CKPT] [--buildings 64] [--threads 2]

Without --model it uses the shipped default model, or a randomly initialised ``small`` model when
none is shipped (its programs have random lengths, so report the tokens/building printed too).
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from arcpro_geo.model.config import model_config
from arcpro_geo.model.data import prepare_points
from arcpro_geo.model.decode import Strategy, generate
from arcpro_geo.model.encoder import collate_voxels
from arcpro_geo.model.net import ArcProModel
from arcpro_geo.model.predictor import DEFAULT_WEIGHTS, Predictor
from arcpro_geo.synth import make_sample


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=None)
    ap.add_argument("--buildings", type=int, default=64)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=10_000)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.model or DEFAULT_WEIGHTS.is_file():
        model = Predictor.load(args.model).model
        which = args.model or str(DEFAULT_WEIGHTS)
    else:
        torch.manual_seed(0)
        model = ArcProModel(model_config("small")).eval()
        which = "untrained small config (no shipped model)"
    clouds = [make_sample(args.seed + i).points for i in range(args.buildings)]
    prepared = [prepare_points(c, model.cfg) for c in clouds]
    batches = []
    for s in range(0, len(prepared), args.batch_size):
        part = prepared[s:s + args.batch_size]
        coords, feats = collate_voxels([(c, f) for _, c, f in part])
        batches.append({"coords": coords, "feats": feats, "batch_size": len(part)})

    with torch.no_grad():
        model.encode(batches[0])                                   # warm-up
        t = time.perf_counter()
        memories = [model.encode(b) for b in batches]
        enc_s = time.perf_counter() - t
        results = {}
        for use_cache in (True, False):
            t = time.perf_counter()
            toks = [generate(model, m, k, Strategy(use_cache=use_cache)) for m, k in memories]
            results[use_cache] = (time.perf_counter() - t, toks)
    n = args.buildings
    mean_tokens = np.mean([len(c[0]) for out in results[True][1] for c in out])
    same = results[True][1] == results[False][1]
    print(f"model: {which}; {n} buildings, batch {args.batch_size}, {args.threads} threads, {mean_tokens:.0f} tokens/building")
    print(f"encoder:              {1000 * enc_s / n:8.2f} ms/building")
    for use_cache, label in ((True, "decode, KV cache:  "), (False, "decode, no cache:  ")):
        dt = results[use_cache][0]
        print(f"{label}   {n / dt:8.1f} buildings/s")
    print(f"KV cache speed-up:    {results[False][0] / results[True][0]:8.2f}x   (identical tokens: {same})")
    print(f"encode + decode:      {n / (enc_s + results[True][0]):8.1f} buildings/s")


if __name__ == "__main__":
    main()
