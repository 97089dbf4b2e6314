"""The yes/no arithmetic on fixed first-token logprob fixtures."""

from __future__ import annotations

import math

import pytest

from evu_programs.probing.logits import belief_value, read_top_logprobs, top_logprobs_of


def test_case_and_space_variants_fold_into_one_word():
    reading = read_top_logprobs(
        [
            ("Yes", math.log(0.4)),
            (" yes", math.log(0.1)),
            ("YES", math.log(0.05)),
            ("\u2581no", math.log(0.2)),
            ("No", math.log(0.05)),
            ("Thought", math.log(0.1)),
        ]
    )
    assert reading.l_yes == pytest.approx(math.log(0.55))
    assert reading.l_no == pytest.approx(math.log(0.25))
    assert reading.s == pytest.approx(math.log(0.55 / 0.25))
    assert not reading.flagged and reading.top_k == 6


def test_words_that_only_start_with_yes_do_not_count():
    reading = read_top_logprobs([("Yesterday", -0.5), ("no", -1.0), ("nothing", -2.0), ("yes", -3.0)])
    assert reading.l_yes == pytest.approx(-3.0) and reading.l_no == pytest.approx(-1.0)


def test_a_missing_no_gets_the_top_k_floor_and_is_flagged():
    reading = read_top_logprobs([("Yes", -0.2), ("Answer", -1.5), ("The", -4.0)])
    assert reading.no_missing and not reading.yes_missing and reading.flagged
    assert reading.l_no == pytest.approx(-4.0)  # the lowest logprob the top-k shows
    assert reading.s == pytest.approx(3.8)


def test_both_missing_give_zero_raw_belief():
    reading = read_top_logprobs([("Thought", -0.1), ("Action", -2.5)])
    assert reading.yes_missing and reading.no_missing and reading.s == 0.0


def test_debiased_belief_and_true_belief_value():
    context = read_top_logprobs([("yes", -0.5), ("no", -2.5)])  # s = 2.0
    bias = read_top_logprobs([("yes", -1.0), ("no", -1.5)])  # b = 0.5
    beta, a = belief_value(context, bias, answer=True)
    assert beta == pytest.approx(1.5) and a == pytest.approx(1.5)
    beta, a = belief_value(context, bias, answer=False)
    assert beta == pytest.approx(1.5) and a == pytest.approx(-1.5)  # a confident belief against the world


def test_reading_an_openai_style_logprobs_object():
    logprobs = {
        "content": [
            {
                "token": "Yes",
                "logprob": -0.3,
                "top_logprobs": [{"token": "Yes", "logprob": -0.3}, {"token": " no", "logprob": -1.7}],
            }
        ]
    }
    assert top_logprobs_of(logprobs) == [("Yes", -0.3), (" no", -1.7)]
    assert top_logprobs_of(None) is None and top_logprobs_of({"content": []}) is None
    with pytest.raises(ValueError):
        read_top_logprobs([])
