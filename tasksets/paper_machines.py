"""The ARM-FM paper's printed reward machines as a LARM source (``--larms paper``).

The appendix prints six machines and the labeling functions of four. They are kept verbatim in
``tasksets/paper/`` (with ``paper.yaml`` naming what is ours: the instructions, Meta-World's
labeling functions and which of our tasks each machine is for), so the verifier's findings on
them are the paper's, not an edited copy's.

Some of them break the paper's own Proposition 1 (Meta-World's positive cycle, KeyCorridor's
and UnlockToUnlock's terminal dominance). They are trained on as printed, their findings shown,
because measuring what that costs is the reason to have them. A machine that cannot be run at
all (Craftium's undeclared u4, or no labeling functions) is refused with its findings.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass

import yaml

from harness.errors import HarnessError
from harness.generation.checks import function_names
from harness.larm.diagnostics import ERROR, Diagnostic
from harness.larm.model import LARM
from harness.larm.text import load_larm
from harness.larm.verifier import verify

HERE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "paper")
MANIFEST = os.path.join(HERE, "paper.yaml")

#: Errors a machine can still be trained on: the product MDP runs, the rewards are just unsafe.
#: Any other error (an undeclared state, a reward without its transition) means the printed
#: machine does not say what happens, so there is nothing faithful to run.
RUNNABLE_ERRORS = frozenset({"positive-reward-cycle", "terminal-dominance"})


class PaperMachineError(HarnessError, ValueError):
    """A task without a paper machine, or a paper machine that cannot be run."""


@dataclass(frozen=True)
class PaperMachine:
    name: str  # the file stem: doorkey, metaworld, ...
    title: str  # the paper's box title
    larm: LARM  # as printed, with our instructions
    labeling_source: str | None  # as printed (MiniGrid), ours (Meta-World), None (Craftium)
    tasks: tuple[str, ...]
    findings: tuple[Diagnostic, ...]

    @property
    def errors(self) -> tuple[Diagnostic, ...]:
        return tuple(d for d in self.findings if d.severity == ERROR)

    @property
    def blocking(self) -> tuple[Diagnostic, ...]:
        """The errors that stop it from being run at all."""
        return tuple(d for d in self.errors if d.code not in RUNNABLE_ERRORS)

    @property
    def runnable(self) -> bool:
        return self.labeling_source is not None and not self.blocking


@functools.cache
def paper_machines() -> dict[str, PaperMachine]:
    """The six machines, in the paper's order, each with the verifier's findings."""
    with open(MANIFEST) as f:
        manifest = yaml.safe_load(f)["machines"]
    out = {}
    for name, entry in manifest.items():
        larm = load_larm(os.path.join(HERE, entry["rm"]))
        larm = larm.with_instructions(entry.get("instructions") or {})
        source = None
        if entry.get("labels"):
            with open(os.path.join(HERE, entry["labels"])) as f:
                source = f.read()
        names = function_names(source) if source is not None else None
        out[name] = PaperMachine(name, entry["title"], larm, source, tuple(entry["tasks"]),
                                 tuple(verify(larm, labeling_functions=names)))
    return out


def machine_for(task_id: str) -> PaperMachine:
    """The paper machine for one of our tasks; an error naming the tasks that have one, or the
    findings that stop this one from running."""
    machines = paper_machines()
    for machine in machines.values():
        if task_id in machine.tasks:
            break
    else:
        have = sorted(t for m in machines.values() if m.runnable for t in m.tasks)
        raise PaperMachineError(f"--larms paper: the paper prints no reward machine for task "
                                f"{task_id}; its machines are for {', '.join(have)}")
    if machine.labeling_source is None:
        raise PaperMachineError(f"--larms paper: the paper's {machine.title} machine (for "
                                f"{task_id}) comes without labeling functions")
    if machine.blocking:
        raise PaperMachineError(
            f"--larms paper: the paper's {machine.title} machine (for {task_id}) cannot be "
            "run as printed: " + "; ".join(str(d) for d in machine.blocking))
    return machine


def findings_text(machine: PaperMachine) -> list[str]:
    """One line per finding, naming the machine: what ``harness train`` prints and logs."""
    return [f"paper machine {machine.title}: {d}" for d in machine.findings
            if d.severity != "info"]
