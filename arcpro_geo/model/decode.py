"""Grammar-constrained decoding: greedy, temperature / top-k / top-p sampling, beam search.

Every step masks the logits with :meth:`GrammarFSM.mask`, so only sentences of the grammar come
out; :func:`tokens_to_program` then decodes and repairs them into valid programs (unit frame).
Decoding is batched over buildings (rows of different memory lengths share one padded memory);
rows that finish are dropped from the batch and from the KV cache, so a long program does not
make every short one pay for its length.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from arcpro_geo.dsl import DEFAULT_TOLERANCE, Grammar, GrammarFSM, Program, Tolerance, decode, repair_program
from arcpro_geo.dsl.fsm import PH_DONE, PH_ERROR, PH_Z

from .decoder import KVCache
from .net import ArcProModel, state_features


@dataclass(frozen=True)
class Strategy:
    """How to pick tokens. ``kind``: "greedy", "sample" or "beam".

    ``candidates`` sequences are returned per building: independent samples for "sample", the
    best beams for "beam" (``beam_size >= candidates``); best-of-K scoring picks among them."""

    kind: str = "greedy"
    temperature: float = 1.0
    top_k: int = 0
    top_p: float = 1.0
    beam_size: int = 4
    candidates: int = 1
    length_penalty: float = 1.0
    seed: int = 0
    use_cache: bool = True

    def __post_init__(self):
        if self.kind not in ("greedy", "sample", "beam"):
            raise ValueError(f"unknown decoding strategy {self.kind!r} (greedy, sample, beam)")
        if self.candidates < 1 or (self.kind == "beam" and self.beam_size < self.candidates):
            raise ValueError("need candidates >= 1 and, for beam search, beam_size >= candidates")
        if self.kind == "greedy" and self.candidates != 1:
            raise ValueError("greedy decoding gives one candidate; use kind='sample' or 'beam' for best-of-K")


def _filter_logits(logits: torch.Tensor, s: Strategy) -> torch.Tensor:
    logits = logits / max(s.temperature, 1e-6)
    if s.top_k > 0:
        kth = torch.topk(logits, min(s.top_k, logits.shape[-1]), dim=-1).values[:, -1:]
        logits = logits.masked_fill(logits < kth, -torch.inf)
    if s.top_p < 1.0:
        sorted_l, order = torch.sort(logits, dim=-1, descending=True)
        probs = torch.softmax(sorted_l, -1)
        drop = probs.cumsum(-1) - probs > s.top_p      # keep the smallest prefix with mass >= top_p
        sorted_l = sorted_l.masked_fill(drop, -torch.inf)
        logits = torch.full_like(logits, -torch.inf).scatter(-1, order, sorted_l)
    return logits


class _Rows:
    """Decoding state of the rows still running: FSM state, prefixes, memory, cache."""

    def __init__(self, model: ArcProModel, memory, mem_mask, use_cache: bool, ground_tokens: np.ndarray | None = None):
        g = model.grammar
        self.model, self.g, self.fsm = model, g, GrammarFSM(g)
        R = memory.shape[0]
        self.s = self.fsm.step(self.fsm.initial(R), np.full(R, g.bos))
        self.ids = np.arange(R)                                             # original row of each row
        self.prefix = torch.full((R, 1), g.bos, dtype=torch.long, device=memory.device)
        self.states = torch.from_numpy(state_features(self.s, g))[:, None].to(memory.device)
        self.memory, self.mem_mask = memory, mem_mask
        self.cache = KVCache(model.cfg.n_layers) if use_cache else None
        self.ground = np.full(R, -1, dtype=np.int64) if ground_tokens is None else np.asarray(ground_tokens, dtype=np.int64)

    def logits(self) -> torch.Tensor:
        """Masked next-token logits (R, V), float32; rows with nothing allowed may only PAD."""
        if self.cache is not None:
            n = self.cache.len
            x = self.model.decode_step(self.prefix[:, n:], self.states[:, n:], self.memory, self.mem_mask, self.cache)
        else:
            x = self.model.decode_step(self.prefix, self.states, self.memory, self.mem_mask, None)
        m = self.fsm.mask(self.s)
        forced = (self.s.phase == PH_Z) & (self.ground >= 0)     # a ground-height prior fixes z
        if forced.any():
            m[forced] = False
            m[forced, self.ground[forced]] = True
        m[~m.any(1), self.g.pad] = True
        return x[:, -1].float().masked_fill(~torch.from_numpy(m).to(x.device), -torch.inf)

    def push(self, tok: np.ndarray) -> None:
        self.s = self.fsm.step(self.s, tok)
        dev = self.prefix.device
        self.prefix = torch.cat([self.prefix, torch.from_numpy(tok).to(dev)[:, None]], 1)
        st = torch.from_numpy(state_features(self.s, self.g)).to(dev)[:, None]
        self.states = torch.cat([self.states, st], 1)

    def select(self, keep: np.ndarray) -> None:
        """Keep / reorder rows by position ``keep``."""
        idx = torch.from_numpy(keep).to(self.prefix.device)
        self.s = self.s.select(keep)
        self.ids, self.ground = self.ids[keep], self.ground[keep]
        self.prefix, self.states = self.prefix[idx], self.states[idx]
        self.memory, self.mem_mask = self.memory[idx], self.mem_mask[idx]
        if self.cache is not None:
            self.cache.select(idx)

    @property
    def finished(self) -> np.ndarray:
        return (self.s.phase == PH_DONE) | (self.s.phase == PH_ERROR)


@torch.no_grad()
def generate(model: ArcProModel, memory: torch.Tensor, mem_mask: torch.Tensor, strategy: Strategy = Strategy(),
             ground_tokens: np.ndarray | None = None) -> list[list[list[int]]]:
    """Token sequences (BOS ... EOS) per building: ``out[b]`` holds ``strategy.candidates``
    sequences, best first for beam search. ``ground_tokens`` (B,) forces the SetGround value
    token of building b where it is >= 0 (a known ground height)."""
    if strategy.kind == "beam":
        return _beam(model, memory, mem_mask, strategy, ground_tokens)
    B, K = memory.shape[0], strategy.candidates
    if K > 1:
        memory, mem_mask = memory.repeat_interleave(K, 0), mem_mask.repeat_interleave(K, 0)
    gt = None if ground_tokens is None else np.repeat(np.asarray(ground_tokens), K)
    rows = _Rows(model, memory, mem_mask, strategy.use_cache, gt)
    gen = torch.Generator(device="cpu").manual_seed(strategy.seed)
    out: list[list[int] | None] = [None] * (B * K)
    for _ in range(model.grammar.max_sequence_length):
        logits = rows.logits()
        if strategy.kind == "greedy":
            tok = logits.argmax(-1)
        else:
            probs = torch.softmax(_filter_logits(logits, strategy), -1).cpu()
            tok = torch.multinomial(probs, 1, generator=gen)[:, 0]
        rows.push(tok.cpu().numpy())
        fin = rows.finished
        for r in np.nonzero(fin)[0]:
            out[rows.ids[r]] = rows.prefix[r].tolist()
        if fin.all():
            break
        if fin.any():
            rows.select(np.nonzero(~fin)[0])
    return [[out[b * K + k] for k in range(K)] for b in range(B)]


def _beam(model: ArcProModel, memory, mem_mask, s: Strategy, ground_tokens) -> list[list[list[int]]]:
    B, W, g = memory.shape[0], s.beam_size, model.grammar
    gt = None if ground_tokens is None else np.repeat(np.asarray(ground_tokens), W)
    rows = _Rows(model, memory.repeat_interleave(W, 0), mem_mask.repeat_interleave(W, 0), s.use_cache, gt)
    scores = torch.full((B, W), -torch.inf)
    scores[:, 0] = 0.0                      # all beams start equal: expand only the first
    building = np.arange(B)                 # building of each group of W rows still running
    results: list[list[list[int]]] = [[] for _ in range(B)]
    for _ in range(g.max_sequence_length):
        lp = torch.log_softmax(rows.logits(), -1).cpu()                   # (R, V)
        done = torch.from_numpy(rows.finished)
        lp[done] = -torch.inf
        lp[done, g.pad] = 0.0               # finished beams carry on with PAD at no cost
        G, V = len(building), lp.shape[1]
        cand = (scores[:, :, None] + lp.view(G, W, V)).view(G, W * V)
        scores, idx = torch.topk(cand, W, dim=-1)
        parent = (idx // V).numpy() + np.arange(G)[:, None] * W
        rows.select(parent.reshape(-1))
        tok = (idx % V).numpy().reshape(-1)
        was_done = rows.finished
        tok[was_done] = g.pad
        rows.push(tok)
        fin_groups = rows.finished.reshape(G, W).all(1) | ~torch.isfinite(scores).any(1).numpy()
        for gi in np.nonzero(fin_groups)[0]:
            results[building[gi]] = _rank(rows, scores[gi], gi * W, W, s, g.pad)
        if fin_groups.all():
            break
        if fin_groups.any():
            keep = np.nonzero(~fin_groups)[0]
            rows.select((keep[:, None] * W + np.arange(W)[None]).reshape(-1))
            scores, building = scores[keep], building[keep]
    return results


def _rank(rows: _Rows, scores: torch.Tensor, start: int, W: int, s: Strategy, pad: int) -> list[list[int]]:
    seqs = []
    for w in range(W):
        if not torch.isfinite(scores[w]):
            continue
        toks = [t for t in rows.prefix[start + w].tolist() if t != pad]
        seqs.append((float(scores[w]) / max(len(toks), 1) ** s.length_penalty, toks))
    seqs.sort(key=lambda x: -x[0])
    return [t for _, t in seqs[:s.candidates]]


def tokens_to_program(tokens: list[int], grammar: Grammar, tol: Tolerance = DEFAULT_TOLERANCE) -> Program:
    """Decode a grammar sentence and repair its geometry: a valid program in the unit frame."""
    return repair_program(decode(tokens, grammar), tol)
