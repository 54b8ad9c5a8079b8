"""ACT's temporal ensembler against a hand computation."""

import math

import numpy as np
import pytest

from biact_drake.autonomy.ensembler import TemporalEnsembler


def test_weighted_average_of_the_chunks_covering_a_step():
    ensembler = TemporalEnsembler(chunk_size=3, m=0.5)
    a = np.array([[1.0], [2.0], [3.0]])
    b = np.array([[10.0], [20.0], [30.0]])
    c = np.array([[100.0], [200.0], [300.0]])
    # Step 0: only chunk a covers it.
    assert ensembler.step(a) == pytest.approx([1.0])
    # Step 1: a[1] (oldest, weight 1) and b[0] (weight e^-0.5).
    w1 = math.exp(-0.5)
    assert ensembler.step(b) == pytest.approx([(2.0 + w1 * 10.0) / (1 + w1)])
    # Step 2: a[2], b[1], c[0] with weights 1, e^-0.5, e^-1.
    w2 = math.exp(-1.0)
    assert ensembler.step(c) == pytest.approx([(3.0 + w1 * 20.0 + w2 * 100.0) / (1 + w1 + w2)])
    # Step 3, no new chunk: a has expired; b[2] (weight 1) and c[1] (e^-0.5).
    assert ensembler.step() == pytest.approx([(30.0 + w1 * 200.0) / (1 + w1)])
    # Step 4: only c[2].
    assert ensembler.step() == pytest.approx([300.0])
    with pytest.raises(RuntimeError, match="no chunk covers"):
        ensembler.step()


def test_act_default_rate_and_vector_actions():
    ensembler = TemporalEnsembler(chunk_size=100)
    assert ensembler.m == 0.01
    first = np.tile(np.arange(15.0), (100, 1))
    second = first + 1.0
    ensembler.step(first)
    action = ensembler.step(second)
    w = math.exp(-0.01)
    np.testing.assert_allclose(action, (first[1] + w * second[0]) / (1 + w))
    ensembler.reset()
    np.testing.assert_allclose(ensembler.step(second), second[0])


def test_rejects_a_chunk_of_the_wrong_length():
    with pytest.raises(ValueError, match=r"\(3, D\)"):
        TemporalEnsembler(chunk_size=3).step(np.zeros((4, 15)))


def test_a_negative_rate_weighs_the_newer_chunks_more():
    ensembler = TemporalEnsembler(chunk_size=3, m=-1.0)
    old, new = np.zeros((3, 1)), np.ones((3, 1))
    ensembler.step(old)
    # Step 1: the old chunk's entry weighs 1, the new chunk's e^1.
    assert ensembler.step(new) == pytest.approx([math.e / (1 + math.e)])


def test_a_rate_whose_weights_overflow_is_refused():
    TemporalEnsembler(chunk_size=101, m=-7.0)  # exp(700): the largest finite weight allowed
    with pytest.raises(ValueError, match=r">= -7 for chunks of 101"):
        TemporalEnsembler(chunk_size=101, m=-7.1)
    with pytest.raises(ValueError, match="finite"):
        TemporalEnsembler(chunk_size=3, m=math.nan)
