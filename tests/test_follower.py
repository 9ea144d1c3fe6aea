"""The rule-based follower reads only the prompts (docs/simulator.md, "Baselines")."""

from __future__ import annotations

import inspect

import pytest

import fastsmartway as fsw
from fastsmartway import sim
from fastsmartway.factory import NavigatorFactory
from fastsmartway.sim.follower import parse_instruction


def test_it_is_built_with_no_arguments_and_holds_no_world():
    assert not [p for p in inspect.signature(sim.FollowerMLLM).parameters]
    follower = sim.FollowerMLLM()
    assert not any(isinstance(v, (sim.Simulator, sim.Scene)) for v in vars(follower).values())


def test_the_instruction_becomes_subgoals():
    plan = parse_instruction(
        "Walk out of the bedroom and turn left. Turn sharply right at the couch in the living "
        "room. Bear left near the refrigerator. Go through the doorway into the corridor. "
        "Stop next to the tub in the bathroom."
    )
    assert [(g.turn_deg, g.landmark, g.room, g.goal) for g in plan] == [
        (90.0, None, None, False),
        (-135.0, "sofa", "living room", False),
        (45.0, "fridge", None, False),
        (None, None, "hallway", False),
        (None, "bathtub", "bathroom", True),
    ]


def test_it_answers_every_phase_with_valid_json_and_no_tokens():
    env = sim.ProceduralEnvironment()
    episode = sim.procedural_episodes(1, 5)[0]
    env.reset(episode)
    nav = NavigatorFactory("follower", fsw.AgentConfig())(env)
    result = nav.run(episode.instruction)
    phases = {r.phase for r in nav.records}
    assert "initial" in phases
    assert "step" in phases
    assert all(r.failure is None for r in nav.records)
    assert result.stop_called or len(nav.records) == fsw.AgentConfig().max_steps
    assert all(r.decision is not None for r in nav.records)
    nav.close()


def _success_rate(mllm: str, seeds: range) -> float:
    env = sim.ProceduralEnvironment()
    wins = 0
    for seed in seeds:
        episode = sim.procedural_episodes(1, seed)[0]
        env.reset(episode)
        nav = NavigatorFactory(mllm, fsw.AgentConfig())(env)
        result = nav.run(episode.instruction)
        wins += result.stop_called and env.simulator.distance_to_goal() < 3.0
        nav.close()
    return wins / len(seeds)


def test_it_follows_instructions_far_better_than_chance():
    """On 16 episodes (measured 0.31 when written; random: 0.0)."""
    follower, chance = (
        _success_rate("follower", range(100, 116)),
        _success_rate("random", range(100, 116)),
    )
    assert follower >= 0.12, (follower, chance)
    assert follower > chance, (follower, chance)


def test_a_prompt_without_an_instruction_is_refused_by_name():
    from fastsmartway.chat import Message, Prompt, TextPart

    prompt = Prompt((Message("user", (TextPart("Step 1.\nImages:\n"),)),), phase="step",
                    reply_keys=("Thought", "Selected Image", "Action Option", "Degree",
                                "Safe Distance"))  # fmt: skip
    with pytest.raises(fsw.InvalidInputError, match="expected an 'Instruction:' line"):
        sim.FollowerMLLM().complete(prompt)


def test_one_follower_over_two_episodes_answers_as_two_fresh_ones():
    """Its state starts over with every initial prompt: nothing of one episode leaks."""
    env = sim.ProceduralEnvironment()
    shared = sim.FollowerMLLM()
    for seed in (7, 8):
        episode = sim.procedural_episodes(1, seed)[0]
        answers = []
        for model in (shared, sim.FollowerMLLM()):
            env.reset(episode)
            nav = fsw.Navigator(model, env.simulator, env.simulator,
                                tagger=sim.GroundTruthTagger(env.simulator))  # fmt: skip
            nav.run(episode.instruction)
            answers.append([r.decision.to_json_dict() for r in nav.records if r.decision])
            nav.close()
        assert answers[0] == answers[1], seed


def test_a_drive_the_clamp_cut_short_is_followed_by_a_step_aside():
    """A drive that shortened the distance ahead by less than half of what it asked (the robot's
    clamp stopped it at something beside the way) is not asked again: the next answer steps
    aside toward the more open 30-degree view; a drive that got there is not second-guessed."""
    from fastsmartway.sim.follower import SIDESTEP_M, _View

    views = [_View(1, 30.0, ()), _View(2, 0.0, ()), _View(3, -30.0, ())]
    before = {60.0: 3.0, 30.0: 2.2, 0.0: 3.5, -30.0: 1.0, -60.0: 1.0}
    outcomes = {}
    for name, ahead in (("clamped", 3.3), ("arrived", 1.0)):
        follower = sim.FollowerMLLM()
        follower._start("Walk forward. Walk into the kitchen. Stop in the kitchen.")
        first = follower._step(views, before, False)
        assert (first.option, first.image) == ("A", 2)
        assert first.safe == pytest.approx(2.5)
        outcomes[name] = follower._step(views, {**before, 0.0: ahead}, False)
    aside = outcomes["clamped"]
    assert aside.thought == "The last move went nowhere; stepping aside."
    assert (aside.option, aside.image) == ("A", 1)  # left 30 is more open than right 30
    assert 0.0 < aside.safe <= SIDESTEP_M
    assert "went nowhere" not in outcomes["arrived"].thought
