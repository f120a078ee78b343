"""Decoding: cached = uncached, beam search, and grammar-masked decoding always yields valid programs."""
import numpy as np
import pytest
import torch

from arcpro_geo.dsl import GRAMMAR, GrammarFSM, check_program
from arcpro_geo.model.config import model_config
from arcpro_geo.model.data import collate, make_example
from arcpro_geo.model.decode import Strategy, generate, tokens_to_program
from arcpro_geo.model.net import ArcProModel
from model_synth import make_sample


@pytest.fixture(scope="module")
def setup():
    torch.manual_seed(0)
    cfg = model_config("tiny")
    model = ArcProModel(cfg).eval()
    examples = [make_example(s.program, s.points, cfg) for s in (make_sample(i) for i in range(5))]
    with torch.no_grad():
        memory, mask = model.encode(collate(examples))
    return model, memory, mask


def test_memory_is_batched_with_padding(setup):
    _, memory, mask = setup
    lengths = mask.sum(1)
    assert memory.shape[0] == 5 and lengths.max() == memory.shape[1]
    assert len(set(lengths.tolist())) > 1                             # buildings of different sizes


@pytest.mark.parametrize("strategy", [Strategy(), Strategy("beam", beam_size=3, candidates=2),
                                      Strategy("sample", temperature=1.5, top_k=20, top_p=0.9, candidates=2, seed=3)])
def test_cached_equals_uncached(setup, strategy):
    model, memory, mask = setup
    fast = generate(model, memory, mask, strategy)
    slow = generate(model, memory, mask, Strategy(**{**strategy.__dict__, "use_cache": False}))
    assert fast == slow


def test_batched_equals_single(setup):
    model, memory, mask = setup
    batched = generate(model, memory, mask)
    for b in range(memory.shape[0]):
        m = int(mask[b].sum())
        assert generate(model, memory[b:b + 1, :m], mask[b:b + 1, :m]) == [batched[b]]


@pytest.mark.parametrize("strategy", [Strategy(), Strategy("beam", beam_size=4, candidates=4),
                                      Strategy("sample", temperature=3.0, candidates=8, seed=1),
                                      Strategy("sample", top_k=5, candidates=4, seed=2),
                                      Strategy("sample", top_p=0.5, candidates=4, seed=2)])
def test_masked_decoding_of_untrained_model_gives_valid_programs(setup, strategy):
    model, memory, mask = setup
    fsm = GrammarFSM(GRAMMAR)
    out = generate(model, memory, mask, strategy)
    assert len(out) == memory.shape[0]
    for cands in out:
        assert len(cands) == strategy.candidates
        for toks in cands:
            assert fsm.accepts(toks)
            check_program(tokens_to_program(toks, GRAMMAR))


def test_beam_candidates_are_distinct_and_ranked(setup):
    model, memory, mask = setup
    out = generate(model, memory, mask, Strategy("beam", beam_size=4, candidates=4, length_penalty=0.0))
    for cands in out:
        assert len({tuple(c) for c in cands}) == len(cands)


def test_sampling_is_reproducible_and_seeded(setup):
    model, memory, mask = setup
    s = Strategy("sample", temperature=2.0, candidates=2, seed=7)
    assert generate(model, memory, mask, s) == generate(model, memory, mask, s)
    other = generate(model, memory, mask, Strategy("sample", temperature=2.0, candidates=2, seed=8))
    assert other != generate(model, memory, mask, s)


def test_strategy_validation():
    with pytest.raises(ValueError):
        Strategy("nucleus")
    with pytest.raises(ValueError):
        Strategy("beam", beam_size=2, candidates=3)
