"""Execution-based LARM verdicts: machines built to pass and to fail each one; the judge's
answer parsing and its agreement statistics; a real judge model (the embedded SmolLM2)."""

import numpy as np
import pytest

from harness.eval.correctness import (_accepts, judge_artifact, map_events, rates,
                                      reference_values, rollout_samples,
                                      structure_counterexample)
from harness.eval.judge import (JudgeError, JudgeVerdict, agreement, check_families,
                                parse_answer)
from harness.larm.text import parse_larm
from tasksets.registry import load_taskset

REF_LABELS = open("tasksets/reference/minigrid/doorkey_labels.py").read()
RENAMED = (REF_LABELS.replace("has_key", "got_key").replace("not_got_key", "lost_key")
           .replace("is_door_in_env_open", "door_open").replace("at_goal", "on_goal"))


def machine(body: str, rewards: str):
    return parse_larm("REWARD_MACHINE:\n" + body + "REWARD_FUNCTION:\n" + rewards)


RENAMED_BODY = """STATES: a, b, c, d
INITIAL_STATE: a
TRANSITION_FUNCTION:
(a, got_key) -> b
(b, door_open) -> c
(b, lost_key) -> a
(c, on_goal) -> d
"""
RENAMED_RM = machine(RENAMED_BODY, "(a, got_key, b) -> 0.2\n(b, door_open, c) -> 0.3\n"
                     "(b, lost_key, a) -> -0.2\n(c, on_goal, d) -> 1\n")


@pytest.fixture(scope="module")
def doorkey():
    task = load_taskset("minigrid-doorkey").task("doorkey-6x6")
    samples = rollout_samples(task, n_random=24, solved=2)
    return task, samples, reference_values(task, samples)


def verdict(doorkey, larm, source):
    task, samples, ref_values = doorkey
    return judge_artifact("fm", "test", task, larm, source, samples, ref_values)


def test_rollout_samples_reach_every_reference_event(doorkey):
    _, samples, ref_values = doorkey
    assert len(samples) > 24  # the solved episodes add their states
    assert all(v.any() for v in ref_values.values()), {k: int(v.sum())
                                                       for k, v in ref_values.items()}


def test_the_reference_artifact_is_fully_correct(doorkey):
    task = doorkey[0]
    ref = task.reference()
    v = verdict(doorkey, ref.larm, ref.labeling_source)
    assert v.fully_correct and not v.reasons
    assert v.mapping == {e: e for e in ref.larm.events}


def test_renamed_events_are_mapped_by_what_their_functions_compute(doorkey):
    v = verdict(doorkey, RENAMED_RM, RENAMED)
    assert v.fully_correct, v.reasons
    assert v.mapping == {"got_key": "has_key", "door_open": "is_door_in_env_open",
                         "lost_key": "not_has_key", "on_goal": "at_goal"}


def test_no_machine_fails_parses_and_everything_after(doorkey):
    v = verdict(doorkey, None, None)
    assert not (v.parses or v.verifies or v.structure or v.labeling or v.fully_correct)
    assert "parses" in v.reasons


def test_a_positive_reward_cycle_fails_verifies_only(doorkey):
    # Losing the key no longer costs what picking it up paid: a -> b -> a farms +0.2.
    farm = machine(RENAMED_BODY, "(a, got_key, b) -> 0.2\n(b, door_open, c) -> 0.3\n"
                   "(c, on_goal, d) -> 1\n")
    v = verdict(doorkey, farm, RENAMED)
    assert v.parses and not v.verifies and "positive-reward-cycle" in v.reasons["verifies"]
    assert v.structure and v.labeling and not v.fully_correct


def test_a_machine_that_skips_the_door_fails_structure_with_a_counterexample(doorkey):
    skip = machine("""STATES: a, b, d
INITIAL_STATE: a
TRANSITION_FUNCTION:
(a, got_key) -> b
(b, on_goal) -> d
""", "(a, got_key, b) -> 0.2\n(b, on_goal, d) -> 1\n")
    v = verdict(doorkey, skip, RENAMED)
    assert v.parses and v.verifies and v.labeling
    assert not v.structure and v.counterexample
    word = [frozenset(x) for x in v.counterexample]
    ref = doorkey[0].reference().larm
    assert _accepts(skip, word, v.mapping, True) != _accepts(ref, word, {}, False)
    assert "reaches a final state" in v.reasons["structure"]


def test_a_wrong_function_that_still_maps_fails_labeling_only(doorkey):
    never = RENAMED.replace("def on_goal(env):", "def on_goal(env):\n    return False\n\n\n"
                            "def unused_goal(env):")
    v = verdict(doorkey, RENAMED_RM, never)
    assert v.mapping["on_goal"] == "at_goal"  # mostly False anyway: the meaning is clear
    assert v.structure and not v.labeling
    assert "on_goal agrees with at_goal on" in v.reasons["labeling"]


def test_a_function_that_raises_fails_labeling_and_names_the_probe(doorkey):
    broken = RENAMED.replace("def door_open(env):", "def door_open(env):\n    return 1 / 0\n\n\n"
                             "def unused_door(env):")
    v = verdict(doorkey, RENAMED_RM, broken)
    assert not v.labeling and "labeling-probe-exception" in v.reasons["labeling"]
    assert not v.structure  # door_open's meaning is unknown, so the check cannot be made


def test_an_event_without_a_counterpart_fails_structure_with_its_best_match():
    mapping, why = map_events({"x": np.array([1, 0, 1, 0], bool)},
                              {"k": np.array([1, 1, 1, 1], bool)})
    assert mapping == {} and "x matches no reference predicate (best k at 50%" in why["x"]


def test_equivalent_machines_have_no_counterexample_and_priority_matters():
    ref = machine("STATES: u0, u1, u2\nINITIAL_STATE: u0\nTRANSITION_FUNCTION:\n"
                  "(u0, goal) -> u2\n(u0, trap) -> u1\n",
                  "(u0, goal, u2) -> 1\n")
    swapped = machine("STATES: u0, u1, u2\nINITIAL_STATE: u0\nTRANSITION_FUNCTION:\n"
                      "(u0, trap) -> u1\n(u0, goal) -> u2\n",
                      "(u0, goal, u2) -> 1\n")
    ident = {"goal": "goal", "trap": "trap"}
    assert structure_counterexample(ref, ref, ident) is None
    # The event sequences apart are the same; the two differ only when both hold at once.
    assert structure_counterexample(swapped, ref, ident) is None
    word = structure_counterexample(swapped, ref, ident, [frozenset({"goal", "trap"})])
    assert word == [frozenset({"goal", "trap"})]


def test_rates_carry_wilson_intervals(doorkey):
    task = doorkey[0]
    ref = task.reference()
    vs = [verdict(doorkey, ref.larm, ref.labeling_source), verdict(doorkey, None, None)]
    r = rates(vs)
    assert r["fully_correct"]["rate"] == 0.5 and r["fully_correct"]["tasks"] == 2
    assert r["fully_correct"]["low"] < 0.5 < r["fully_correct"]["high"]


def test_xland_reference_artifact_is_fully_correct_on_solved_states():
    task = load_taskset("xland-1").tasks[0]
    samples = rollout_samples(task, n_random=8, solved=1)
    ref_values = reference_values(task, samples)
    assert all(v.any() for v in ref_values.values())  # the solver makes every product
    ref = task.reference()
    v = judge_artifact("reference", "reference", task, ref.larm, ref.labeling_source,
                       samples, ref_values)
    assert v.fully_correct, v.reasons


# ---------------------------------------------------------------- the judge


def test_judge_agreement_kappa_and_unreadable_answers():
    from sklearn.metrics import cohen_kappa_score

    class V:  # the execution verdict's fields that agreement reads
        def __init__(self, t, s, lab):
            self.fm, self.task_id, self.structure, self.labeling = "fm", t, s, lab
            self.fully_correct = s and lab

    exe = [V("a", True, True), V("b", False, True), V("c", True, False), V("d", False, False)]
    judged = [JudgeVerdict("a", "fm", True, True, ""), JudgeVerdict("b", "fm", True, True, ""),
              JudgeVerdict("c", "fm", True, False, ""), JudgeVerdict("d", "fm", None, None, "?")]
    out = agreement(exe, judged)
    assert out["structure"]["unreadable"] == 1 and out["structure"]["judged"] == 3
    assert out["structure"]["kappa"] == pytest.approx(
        cohen_kappa_score([True, False, True], [True, True, True]))
    assert out["labeling"]["agreement"] == 1.0 and out["labeling"]["kappa"] == 1.0


def test_kappa_is_undefined_when_both_raters_give_one_label():
    class V:
        fm, task_id, structure, labeling, fully_correct = "fm", "a", True, True, True

    out = agreement([V()], [JudgeVerdict("a", "fm", True, True, "")])
    assert out["structure"]["kappa"] is None and out["structure"]["agreement"] == 1.0


def test_the_judge_must_be_of_another_family():
    check_families("qwen", ["gemma", "llama"])
    with pytest.raises(JudgeError, match="qwen family"):
        check_families("qwen", ["gemma", "qwen"])


def test_answers_are_parsed_case_and_space_tolerant():
    assert parse_answer("structure:  correct \n LABELING:INCORRECT") == (True, False)
    assert parse_answer("") == (None, None)


# 0.5-1.5 min of decoding; CI keeps the judge's parsing and kappa tests above and the embedded
# model's grammar decoding in test_llm_serving
@pytest.mark.slow
def test_a_real_judge_model_answers_in_the_grammar():
    from harness.eval.judge import run_judge
    from harness.larm.text import write_larm
    from llm_serving.registry import get_model, make_backend

    ts = load_taskset("minigrid-doorkey")
    task = ts.task("doorkey-5x5")
    ref = task.reference()
    backend = make_backend(get_model("smollm2-135m"))
    try:
        out = run_judge(backend, [(task, "reference", write_larm(ref.larm),
                                   ref.labeling_source)])
    finally:
        backend.close()
    assert len(out) == 1 and out[0].structure is not None and out[0].labeling is not None
    assert out[0].answer.startswith("STRUCTURE: ")
