"""The generation prompts, adapted from the paper's appendix (Prompts): the reward-machine
generator and critic, the labeling-function generator and critic, and (not printed in the paper)
the state-instruction writer. What varies per task is data: the family's environment section
and action set (``Family.environment``, ``Family.actions``), the mission, and the family's
labeling API (``Task.api``).

``PROMPTS_VERSION`` is a hash of every template here, so a manifest says exactly which prompts
produced an artifact, and a change of wording is a new version without anyone remembering to
bump it.
"""

from __future__ import annotations

import hashlib

from harness.families import all_families

RM_FORMAT = """\
REWARD_MACHINE:
STATES: u0, u1, ...
INITIAL_STATE: u0
TRANSITION_FUNCTION:
(u0, <event>) -> u1
(u0, else) -> u0
...
REWARD_FUNCTION:
(u0, <event>, u1) -> X
..."""

SYSTEM = ("You design reward machines for reinforcement learning agents. Follow the required "
          "output format exactly.")

RM_GENERATOR = """\
Environment:
{environment}

Mission:
"{mission}"

---
Your Role: Reward Machine Generator
Generate a concise, correct, and compact reward machine in plaintext, wrapped in ```plaintext```
tags.

Your machine must:
1. Densify the reward signal to guide the agent effectively towards the goal.
2. Use Boolean-predicate events that are functions of the environment state. Do not use raw
   actions as events.
3. Maximize compactness with the fewest states and transitions possible, collapsing irrelevant
   events into a per-state (state, else) -> state transition.
4. Adhere to the strict format provided below. Do not add comments or extra text.
5. Use clear event names that are valid Python function names.
6. Never let the agent gain reward by going around a loop: rewards on any cycle must sum to at
   most zero, and the transition into the final state must pay the most.

Action Set (for reference): {actions}

{rm_format}

Only list non-zero rewards in the REWARD_FUNCTION. All other transitions assume a reward of 0.

Generate the reward machine now."""

RM_CRITIC = """\
Your Role: Reward Machine Critic
Evaluate a candidate reward machine for the {family} environment. Focus on correctness,
compactness, completeness, and format.

Mission the machine must encode:
"{mission}"

Candidate:
```plaintext
{candidate}
```

---
0. Compactness: the fewest possible states and transitions; all irrelevant or zero-reward
   events in a state must be collapsed into a single (state, else) -> state transition.
1. Boolean-Predicate Events: each event is a Boolean predicate of the state, not a raw action,
   and reflects a meaningful state condition.
2. Coverage of Events: every change in key predicates is handled explicitly or aggregated
   under the state's else transition; identify missing edge-case predicates.
3. Dense Rewards + Penalties: positive rewards on progress; penalties or zero rewards on
   regressions; reward magnitudes must not allow reward hacking.
4. Mission Logic: the sequence of states enforces the logic required to solve the task; no
   unreachable states or unintentional loops.
5. Format & Clarity: exactly this format, only non-zero rewards listed, no comments or extra
   text in the block, descriptive Boolean event names:
{rm_format}

Your Response Format: cite specific transitions; list concrete, actionable changes; be concise.
End your response with one of the following two verdicts:
- NO CHANGES NEEDED
- CHANGES REQUIRED followed by a bullet-list of the necessary fixes."""

LF_GENERATOR = """\
Task: Implement each event from the reward machine below as a Python boolean function. Each
function must return True if the event condition holds in the current state, otherwise False.

Mission: "{mission}"

Reward machine:
```plaintext
{larm}
```

Events to implement (one function each, named exactly so): {events}

Guidelines:
- Define one function per event in the RM; each function name must exactly match an event
  name. Do not define a function for the else event.
- Use only this interface:
{api}
- Output Rules: only clean, valid Python code; no comments, explanations, or imports. Wrap your
  final output in triple backticks with a python tag."""

LF_CRITIC = """\
Your Role: Event-Function Critic
You are evaluating Python functions that implement Boolean event predicates for a given reward
machine (RM). Verify that the logic is correct, complete, and aligned with the RM.

Task that the given RM should solve: "{mission}"

Reward machine:
```plaintext
{larm}
```

Functions:
```python
{candidate}
```

Evaluation Criteria:
1. Boolean Predicate Fidelity: each function name exactly matches an event name; the function
   returns True if and only if the predicate holds in the current state.
2. Coverage & Scope: every event has a function; no extra functions.
3. Correct use of the interface:
{api}
4. Clarity & Format: standalone functions, executable code only, no comments or prints.

When you respond: point out missing, misnamed or extraneous functions; highlight incomplete,
incorrect or inefficient logic; suggest precise code fixes. End your review with one of these
two verdicts, exactly as shown:
NO CHANGES NEEDED
or
CHANGES REQUIRED
- [bullet-pointed issues and suggested fixes]"""

INSTRUCTIONS = """\
Mission: "{mission}"

Reward machine:
```plaintext
{larm}
```

Write one short natural-language instruction for each state of this reward machine: what the
agent should do next while the machine is in that state (for a final state: that the task is
done). One line per state, in this form, and nothing else:
{form}"""

AUTOMATIC_FEEDBACK = """\
An automatic check of your answer found these problems:
{problems}
Fix them and answer again in the same format."""

CRITIC_FEEDBACK = """\
A reviewer gave this feedback on your answer:
{feedback}
Revise your answer accordingly and answer again in the same format."""

_TEMPLATES = (SYSTEM, RM_GENERATOR, RM_CRITIC, LF_GENERATOR, LF_CRITIC, INSTRUCTIONS,
              AUTOMATIC_FEEDBACK, CRITIC_FEEDBACK, RM_FORMAT,
              *(f.environment for f in all_families()), *(f.actions for f in all_families()))
PROMPTS_VERSION = hashlib.sha256("\x00".join(_TEMPLATES).encode()).hexdigest()[:12]


def rm_prompt(task) -> str:
    """The first prompt for ``task``'s reward machine."""
    fam = task.kind
    return RM_GENERATOR.format(environment=fam.environment, mission=task.mission,
                               actions=fam.actions, rm_format=RM_FORMAT)


def rm_grammar(states: int = 12, transitions: int = 32, rewards: int = 24,
               name_length: int = 40) -> str:
    """GBNF for one reward machine in the plaintext format, fenced as the prompt asks (for
    backends that enforce grammars). The defaults admit every reference machine of the shipped
    task sets (at most 8 states, 21 transitions, 13 rewards, 32-character names); smaller bounds
    keep a small model that rambles inside its token budget, so its machine still ends."""
    return (
        'root ::= "```plaintext\\n" "REWARD_MACHINE:\\n" "STATES: " names "\\n" '
        '"INITIAL_STATE: " name "\\n" "TRANSITION_FUNCTION:\\n" '
        f'transition{{1,{transitions}}} "REWARD_FUNCTION:\\n" reward{{0,{rewards}}} "```"\n'
        f'names ::= name (", " name){{0,{states - 1}}}\n'
        f'name ::= [a-z] [a-z0-9_]{{0,{name_length - 1}}}\n'
        'transition ::= "(" name ", " name ") -> " name "\\n"\n'
        'reward ::= "(" name ", " name ", " name ") -> " number "\\n"\n'
        'number ::= "-"? [0-9] ("." [0-9]{1,3})?\n')


RM_GRAMMAR = rm_grammar()


def instruction_grammar(states: list[str]) -> str:
    """GBNF that admits exactly one ``state: instruction`` line per state, in order."""
    lines = " ".join(f'"{s}: " text "\\n"' for s in states)
    return f'root ::= {lines}\ntext ::= [A-Za-z] [^\\n]{{2,120}}\n'
