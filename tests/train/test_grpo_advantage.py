"""Rewards and advantages on hand-made groups: GRPO's episode groups, GiGPO's step groups."""

from __future__ import annotations

import math
import statistics

import pytest

from evu_programs.train.grpo_advantage import (
    EpisodeOutcome,
    RewardSpec,
    advantages,
    anchors,
    episode_reward,
    gigpo_step_advantages,
    group_advantages,
    step_rewards,
)

SPEC = RewardSpec(invalid_penalty=0.1, score_weight=0.1)


def outcome(actions, valid, success=False, score=0.0, task="light/stash/1"):
    return EpisodeOutcome(task, success, score, tuple(actions), tuple(valid))


# Three episodes of one task: a success with one invalid action, a failure at half score, and a
# failure with two invalid actions. All three take the same first action; two of them the same
# second one, so they meet again in the state before the third step.
WIN = outcome(["go to hall", "jump", "take key"], [True, False, True], success=True, score=100)
HALF = outcome(["go to hall", "jump", "look"], [True, False, True], score=50)
LOST = outcome(["go to hall", "fly", "fly"], [True, False, False], score=0)


def test_episode_reward_is_success_score_tiebreak_minus_penalty():
    assert episode_reward(WIN, SPEC) == pytest.approx(1 + 0.1 - 0.1)
    assert episode_reward(HALF, SPEC) == pytest.approx(0.05 - 0.1)
    assert episode_reward(LOST, SPEC) == pytest.approx(-0.2)
    # the score only breaks ties: no failure outscores a success, whatever its score
    assert episode_reward(outcome(["a"], [True], score=100), SPEC) < episode_reward(
        outcome(["a"], [True], success=True, score=0), SPEC
    )
    for o in (WIN, HALF, LOST):  # the step rewards add up to the episode's
        assert sum(step_rewards(o, SPEC)) == pytest.approx(episode_reward(o, SPEC))
    assert step_rewards(LOST, SPEC) == pytest.approx([0.0, -0.1, -0.1])


def test_grpo_advantages_by_hand():
    rewards = [1.0, -0.05, -0.2]
    mean = (1.0 - 0.05 - 0.2) / 3
    std = math.sqrt(sum((r - mean) ** 2 for r in rewards) / 2)  # the sample deviation, as TRL
    expected = [(r - mean) / (std + 1e-4) for r in rewards]
    assert group_advantages(rewards) == pytest.approx(expected)
    per_step = advantages([WIN, HALF, LOST], SPEC, "grpo")
    assert [len(row) for row in per_step] == [3, 3, 3]
    for row, value in zip(per_step, expected, strict=True):  # every step takes its episode's value
        assert row == pytest.approx([value] * 3)
    assert sum(expected) == pytest.approx(0.0, abs=1e-9)
    assert group_advantages([0.3, 0.3, 0.3]) == [0.0, 0.0, 0.0]  # no signal in a tied group


def test_gigpo_step_groups_by_hand():
    keys = [anchors(o) for o in (WIN, HALF, LOST)]
    assert keys[0][0] == keys[1][0] == keys[2][0]  # the same start state
    assert keys[0][1] == keys[1][1] == keys[2][1]  # all took "go to hall"
    assert keys[0][2] == keys[1][2] != keys[2][2]  # two took "jump", LOST took "fly"
    assert anchors(WIN)[0] != anchors(outcome(WIN.actions, WIN.valid, task="light/stash/2"))[0]

    gamma = 0.5
    steps = gigpo_step_advantages([WIN, HALF, LOST], SPEC, gamma=gamma)

    def returns(o):
        r = step_rewards(o, SPEC)
        return [sum(gamma**k * x for k, x in enumerate(r[t:])) for t in range(len(r))]

    ret = [returns(o) for o in (WIN, HALF, LOST)]

    def norm(values):
        mean, std = statistics.fmean(values), statistics.stdev(values)
        return [(v - mean) / (std + 1e-4) for v in values]

    first = norm([ret[0][0], ret[1][0], ret[2][0]])  # steps 0 and 1: all three share the state
    second = norm([ret[0][1], ret[1][1], ret[2][1]])
    third = norm([ret[0][2], ret[1][2]])  # step 2: WIN and HALF share it, LOST is alone
    assert steps[0] == pytest.approx([first[0], second[0], third[0]])
    assert steps[1] == pytest.approx([first[1], second[1], third[1]])
    assert steps[2] == pytest.approx([first[2], second[2], 0.0])  # alone in its step group: 0
    assert steps[0][2] != steps[1][2]  # the step groups do separate what the episode level ties

    combined = advantages([WIN, HALF, LOST], SPEC, "gigpo", gamma=gamma, step_weight=0.5)
    episode = group_advantages([episode_reward(o, SPEC) for o in (WIN, HALF, LOST)])
    for e in range(3):
        assert combined[e] == pytest.approx([episode[e] + 0.5 * s for s in steps[e]])


def test_unknown_estimator_is_refused():
    with pytest.raises(ValueError, match="estimator"):
        advantages([WIN, HALF], SPEC, "ppo")


# -- verl-agent's reward, normalisation and observation anchors ------------------------------------

VERL = RewardSpec(invalid_penalty=0.1, kind="verl-agent", success_reward=10.0)


def test_verl_agent_reward_puts_won_on_every_step_and_the_penalty_on_its_step():
    from evu_programs.train.grpo_advantage import sample_rewards

    assert sample_rewards(WIN, VERL) == pytest.approx([10.0, 9.9, 10.0])
    assert sample_rewards(LOST, VERL) == pytest.approx([0.0, -0.1, -0.1])
    # ours: every step shares the episode's reward, so 11 invalid actions sink a success below
    # a clean failure; verl-agent's success keeps 10 on every valid step whatever the rest did
    sloppy_win = outcome(["a"] * 12, [True] + [False] * 11, success=True, score=100)
    clean_loss = outcome(["a"], [True])
    assert episode_reward(sloppy_win, SPEC) < episode_reward(clean_loss, SPEC) + 0.1
    assert sample_rewards(sloppy_win, VERL)[0] == 10.0 > sample_rewards(clean_loss, VERL)[0]
    for o in (WIN, HALF, LOST):
        assert sum(step_rewards(o, VERL)) == pytest.approx(episode_reward(o, VERL))


def test_normalising_over_every_step_sample_of_the_group():
    from evu_programs.train.grpo_advantage import Normalisation

    rows = [[10.0, 9.9, 10.0], [0.0, -0.1, 0.0], [0.0, -0.1, -0.1]]  # WIN, HALF, LOST under verl-agent
    flat = [r for row in rows for r in row]
    mean, std = statistics.fmean(flat), statistics.stdev(flat)
    got = advantages([WIN, HALF, LOST], VERL, "grpo", norm=Normalisation(over="steps"))
    assert sum(got, []) == pytest.approx([(r - mean) / (std + 1e-4) for r in flat])
    centred = advantages([WIN, HALF, LOST], VERL, "grpo", norm=Normalisation(over="steps", std=False))
    assert sum(centred, []) == pytest.approx([r - mean for r in flat])
    # over episodes without the std: each episode's reward minus the mean of the three
    rewards = [episode_reward(o, SPEC) for o in (WIN, HALF, LOST)]
    plain = advantages([WIN, HALF, LOST], SPEC, "grpo", norm=Normalisation(std=False))
    assert [row[0] for row in plain] == pytest.approx([r - statistics.fmean(rewards) for r in rewards])


def test_observation_anchors_group_identical_observations_revisits_included():
    """verl-agent's rule by hand: within a group, steps acting on the same observation text form
    one step group, wherever they fall; the first step of every episode acts on the start."""
    from evu_programs.train.grpo_advantage import Normalisation, grouped_share

    # observation after each step; A revisits "hall" (after steps 0 and 2), B reaches "hall" at once
    a = EpisodeOutcome("t", False, 0.0, ("go hall", "go den", "go hall", "take key"),
                       (True, True, True, True), ("hall", "den", "hall", "key taken"))  # fmt: skip
    b = EpisodeOutcome("t", True, 100.0, ("go hall", "take key"), (True, True), ("hall", "key taken"))
    keys_a, keys_b = anchors(a, anchor="observation"), anchors(b, anchor="observation")
    assert keys_a[1] == keys_a[3] == keys_b[1] == "hall"  # three steps taken in the hall
    assert keys_a[0] == keys_b[0] and keys_a[2] == "den"
    assert grouped_share([a, b], anchor="observation") == pytest.approx(5 / 6)  # all but "den"
    # by actions, A's revisit of the hall (after go den) has another history: only the first two
    # steps of each meet
    assert grouped_share([a, b]) == pytest.approx(4 / 6)
    norm = Normalisation(anchor="observation", std=False)
    steps = gigpo_step_advantages([a, b], SPEC, gamma=1.0, norm=norm)
    ra, rb = step_rewards(a, SPEC), step_rewards(b, SPEC)
    hall = [sum(ra[1:]), sum(ra[3:]), sum(rb[1:])]  # the returns from the three hall steps
    expected_hall = [v - statistics.fmean(hall) for v in hall]
    assert [steps[0][1], steps[0][3], steps[1][1]] == pytest.approx(expected_hall)
    assert steps[0][2] == 0.0  # alone in its step group


def test_the_paper_recipe_fills_what_is_not_given():
    from evu_programs.train.grpo_config import GrpoConfig

    paper = GrpoConfig(recipe="paper")
    assert (paper.reward, paper.group_norm, paper.loss_agg, paper.tasks_per_step) == (
        "verl-agent", "steps", "token-mean", 16,
    )  # fmt: skip
    assert paper.weight_decay == 0.01 and paper.anchor == "observation"
    assert GrpoConfig(recipe="paper", tasks_per_step=2).tasks_per_step == 2  # a given setting wins
    assert GrpoConfig().reward == "ours" and GrpoConfig().loss_agg == "seq-mean"
    again = GrpoConfig(**GrpoConfig(recipe="paper", loss_agg="seq-mean").model_dump())
    assert again.loss_agg == "seq-mean"  # a dump read back keeps what it says
    # a setting given over the recipe is a departure from the paper, as the table's are
    reduced = GrpoConfig(recipe="paper", tasks_per_step=2, gradient_checkpointing=False, steps=10)
    assert reduced.departures() == {
        "steps": (250, 10), "tasks_per_step": (16, 2), "gradient_checkpointing": (True, False),
    }  # fmt: skip
    assert GrpoConfig(recipe="paper").departures() == {}
    assert GrpoConfig().departures()["reward"] == ("verl-agent", "ours")


def test_grouped_share_on_a_real_alfworld_group(tmp_path, monkeypatch, capsys):
    """Four episodes of one generated ALFWorld task (the searching expert, four mistake seeds):
    the observation anchors group every step the action anchors group (the same actions reach
    the same state, hence the same text) and the revisits beside them. The shares are printed
    (docs/grpo.md quotes them)."""
    pytest.importorskip("alfworld")
    import evu_programs as evu
    from evu_programs.envs.alfworld import SPEC, generate_games
    from evu_programs.train.grpo_advantage import grouped_share
    from evu_programs.train.rollout import outcome_of

    generate_games(tmp_path / "games", per_type=1, seed=11, split="train")
    monkeypatch.setenv("ALFWORLD_DATA", str(tmp_path / "games"))
    monkeypatch.setenv("EVU_CATALOGUE_DIR", str(tmp_path / "catalogue"))
    task = SPEC.tasks("train")[0]
    group = []
    for seed in range(4):
        options = {"expert_seed": seed, "expert_failure_rate": 0.3}
        played = evu.annotate("react", env="alfworld", tasks=[task], out=tmp_path / f"s{seed}",
                              annotator="env", env_options=options)  # fmt: skip
        group += [outcome_of(r) for r in played.kept]
    assert len(group) == 4 and len({o.actions for o in group}) > 1  # the seeds made different paths
    by_actions, by_observation = grouped_share(group), grouped_share(group, anchor="observation")
    assert 0 < by_actions <= by_observation <= 1
    with capsys.disabled():
        steps = sum(len(o.actions) for o in group)
        print(f"\nALFWorld group of 4 ({steps} steps): grouped share by actions {by_actions:.2f}, "
              f"by observation {by_observation:.2f}")  # fmt: skip


def test_turn_level_gae_by_hand():
    from evu_programs.train.grpo_advantage import gae, whiten

    rewards, values, gamma, lam = [0.0, -0.1, 1.1], [0.5, 0.2, 0.8], 0.9, 0.8
    d2 = 1.1 + 0.0 - 0.8  # the state after the last step is worth 0
    d1 = -0.1 + 0.9 * 0.8 - 0.2
    d0 = 0.0 + 0.9 * 0.2 - 0.5
    a2 = d2
    a1 = d1 + gamma * lam * a2
    a0 = d0 + gamma * lam * a1
    adv, returns = gae(rewards, values, gamma, lam)
    assert adv == pytest.approx([a0, a1, a2])
    assert returns == pytest.approx([a0 + 0.5, a1 + 0.2, a2 + 0.8])
    # lambda 1, values 0: the discounted return itself
    assert gae(rewards, [0.0] * 3, 0.9, 1.0)[0] == pytest.approx(
        [0.9 * -0.1 + 0.81 * 1.1, -0.1 + 0.9 * 1.1, 1.1]
    )
    assert statistics.fmean(whiten([1.0, 2.0, 6.0])) == pytest.approx(0.0)
    assert statistics.pstdev(whiten([1.0, 2.0, 6.0])) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="choose grpo, gigpo"):
        advantages([WIN, HALF], SPEC, "ppo")  # PPO has no group advantage: it needs the critic
