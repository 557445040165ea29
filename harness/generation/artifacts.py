"""Generation artifacts: one folder per (FM, task) under the run's output folder.

``OUT/<fm>/<task>/`` holds

- ``larm.rm``           the machine in the paper's plaintext format, INSTRUCTIONS block included
                        (absent when no answer ever parsed); ``larm.json`` instead for a
                        machine plaintext cannot hold (a state named like a section header)
- ``labeling.py``       the labeling functions (absent when none were written)
- ``instructions.json`` state -> instruction
- ``transcript.jsonl``  every prompt, answer (with token counts and latency), diagnostic,
                        critic verdict and human comment, in order
- ``verification.json`` status (verified | invalid | no-larm), the critics' approvals and the
                        final diagnostics
- ``manifest.json``     task, task set, FM record (backend, family, size), prompts version,
                        loop settings and seed, harness version and git commit, timings, tokens

A folder is written under a temporary name and renamed into place with its manifest already
inside, so a folder with a manifest is complete: an interrupted run leaves no half artifact,
and a re-run skips exactly the finished tasks. Artifacts are read back as untrusted input.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import os
import re
import shutil
import socket
import time
from dataclasses import dataclass
from typing import Any

from harness.cluster import where
from harness.errors import HarnessError
from harness.larm.model import LARM
from harness.larm.text import (LARMParseError, parse_larm, parse_larm_json, write_larm,
                               write_larm_json)
from harness.provenance import provenance

from .loop import GenerationResult
from .prompts import PROMPTS_VERSION

MANIFEST = "manifest.json"
LOCK = ".writer.lock"
_SAFE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
_TMP = re.compile(r"^\..+\.tmp-\d+-\d+$")


class ArtifactError(HarnessError, ValueError):
    """An artifact folder that cannot be read; the message names the file."""


class ArtifactMissing(ArtifactError):
    """No finished artifact for the task in the folder: none was generated there, or its
    writing never finished. A reader may stand another LARM in; a broken one it may not."""


class ArtifactWriteError(HarnessError, OSError):
    """Artifacts that could not be written (a full disk, a file-size limit, no permission):
    nothing half-written is left where a re-run would trust it."""


def _name(part: str, what: str) -> str:
    if not _SAFE.match(part) or len(part) > 200:
        raise ArtifactError(f"{what} {part!r} cannot name a folder (letters, digits, '.', '_', "
                            "'-' only)")
    return part


def task_dir(out: str, fm: str, task_id: str) -> str:
    return os.path.join(out, _name(fm, "FM name"), _name(task_id, "task id"))


def is_done(out: str, fm: str, task_id: str) -> bool:
    return os.path.isfile(os.path.join(task_dir(out, fm, task_id), MANIFEST))


def _write_text(path: str, text: str) -> str:
    """Write ``text``; returns the SHA-256 of the bytes written. Model text may hold what
    UTF-8 cannot encode (a lone surrogate): escaped, not a crash."""
    data = text.encode("utf-8", errors="backslashreplace")
    with open(path, "wb") as f:
        f.write(data)
    return hashlib.sha256(data).hexdigest()


def _digest(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _dump(path: str, data: Any) -> None:
    with open(path, "w", encoding="utf-8") as f:
        json.dump(data, f, indent=1, sort_keys=False, default=str)
        f.write("\n")


@contextlib.contextmanager
def writer_lock(out: str):
    """Hold the one-writer lock of the generation folder ``out`` (an ``flock`` on
    ``out/.writer.lock``, released when the process ends however it ends). A second writer is
    refused with a message naming the holder; on taking it, the ``.tmp-*`` folders that dead
    writers left are removed, since no live writer can own them any more."""
    os.makedirs(out, exist_ok=True)
    path = os.path.join(out, LOCK)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 500, 0).decode("utf-8", "replace").strip() or "unknown"
            raise ArtifactError(f"{out}: another harness process is writing this generation "
                                f"folder ({holder}); wait for it to finish or pass another "
                                "--out") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()} since "
                      f"{time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}".encode(), 0)
        for fm in os.listdir(out):
            folder = os.path.join(out, fm)
            if os.path.isdir(folder) and not os.path.islink(folder):
                for name in os.listdir(folder):
                    if _TMP.match(name):
                        shutil.rmtree(os.path.join(folder, name), ignore_errors=True)
        yield
    finally:
        os.close(fd)  # closing the descriptor releases the lock


def write_result(out: str, fm: str, result: GenerationResult, manifest: dict[str, Any]) -> str:
    """Write one task's artifacts atomically; returns the folder. An unfinished folder of the
    same task (no manifest) is replaced; a finished one is kept beside as ``.prev-<time>``."""
    final = task_dir(out, fm, result.task_id)
    parent = os.path.dirname(final)
    os.makedirs(parent, exist_ok=True)
    tmp = os.path.join(parent, f".{result.task_id}.tmp-{os.getpid()}-{time.time_ns()}")
    os.makedirs(tmp)
    digests: dict[str, str] = {}  # what was verified, checked again when read back
    try:
        if result.larm is not None:
            try:
                name, text = "larm.rm", write_larm(result.larm)
            except ValueError:  # e.g. a state named FINAL_STATES: the verifier reports it
                name, text = "larm.json", write_larm_json(result.larm)
            digests[name] = _write_text(os.path.join(tmp, name), text)
            _dump(os.path.join(tmp, "instructions.json"), dict(result.larm.instructions))
        if result.labeling_source is not None:
            digests["labeling.py"] = _write_text(os.path.join(tmp, "labeling.py"),
                                                 result.labeling_source)
        with open(os.path.join(tmp, "transcript.jsonl"), "w", encoding="utf-8") as f:
            for record in result.transcript:
                f.write(json.dumps(record, default=str) + "\n")
        _dump(os.path.join(tmp, "verification.json"), {
            "status": result.status, "approved": result.approved,
            "diagnostics": [d.to_dict() for d in result.diagnostics]})
        prompt_tokens, completion_tokens = result.tokens
        _dump(os.path.join(tmp, MANIFEST), {
            "task_id": result.task_id, "status": result.status,
            "prompts_version": PROMPTS_VERSION, **manifest, **provenance(),
            "digests": digests,
            "fm_seconds": round(result.fm_seconds, 3),
            "harness_seconds": round(result.harness_seconds, 3),
            "prompt_tokens": prompt_tokens, "completion_tokens": completion_tokens,
            "ran_on": result.ran_on or where(),
            "written": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())})
        if os.path.isdir(final):
            if os.path.isfile(os.path.join(final, MANIFEST)):
                os.replace(final, f"{final}.prev-{time.strftime('%Y%m%dT%H%M%S')}")
            else:
                shutil.rmtree(final)
        os.replace(tmp, final)
    except OSError as e:
        shutil.rmtree(tmp, ignore_errors=True)
        kept = " (the earlier finished one is kept)" if os.path.isfile(
            os.path.join(final, MANIFEST)) else ""
        raise ArtifactWriteError(
            f"{final}: cannot write task {result.task_id}'s artifacts: "
            f"{e.strerror or e} ({errno.errorcode.get(e.errno, 'OSError')}); nothing of this "
            f"write was kept{kept}, and a re-run generates the task again") from e
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


@dataclass(frozen=True)
class Artifact:
    task_id: str
    status: str
    larm: LARM | None
    labeling_source: str | None
    manifest: dict[str, Any]
    path: str


def read_artifact(out: str, fm: str, task_id: str) -> Artifact:
    """A finished artifact, checked where it is used: its manifest names this task, the
    machine and labeling files are the bytes that were verified (their SHA-256 digests,
    recorded in the manifest at writing), and its LARM parses. An artifact written before
    digests reads as ``unverified``."""
    path = task_dir(out, fm, task_id)
    mpath = os.path.join(path, MANIFEST)
    try:
        with open(mpath, encoding="utf-8") as f:
            manifest = json.load(f)
    except FileNotFoundError:
        raise ArtifactMissing(f"{path}: no finished artifact (no {MANIFEST})") from None
    except (OSError, ValueError) as e:
        raise ArtifactError(f"{mpath}: unreadable manifest: {e}") from None
    if not isinstance(manifest, dict) or manifest.get("task_id") != task_id:
        raise ArtifactError(f"{mpath}: the manifest is not task {task_id}'s")
    status = str(manifest.get("status"))
    digests = manifest.get("digests")
    if not isinstance(digests, dict):  # written before digests: not known to be as verified
        status = "unverified" if status == "verified" else status
        digests = {}
    for name in ("larm.rm", "larm.json", "labeling.py"):
        file = os.path.join(path, name)
        if name in digests and not os.path.isfile(file):
            raise ArtifactError(f"{file}: missing; the manifest records it as verified")
        if os.path.isfile(file) and name not in digests and status == "verified":
            raise ArtifactError(f"{file}: not part of what was verified (the manifest has no "
                                "digest of it); delete it, or the task's folder to generate "
                                "it again")
        if name in digests and _digest(file) != digests[name]:
            raise ArtifactError(f"{file}: changed after it was verified (its SHA-256 differs "
                                f"from {MANIFEST}'s); restore it, or delete the task's folder "
                                "to generate and verify it again")
    larm = source = None
    lf_path = os.path.join(path, "labeling.py")
    for rm_path, parse in ((os.path.join(path, "larm.rm"), parse_larm),
                           (os.path.join(path, "larm.json"), parse_larm_json)):
        if os.path.isfile(rm_path):
            try:
                with open(rm_path, encoding="utf-8") as f:
                    larm = parse(f.read(), rm_path)
            except (OSError, UnicodeDecodeError, LARMParseError) as e:
                raise ArtifactError(f"{rm_path}: {e}") from None
            break
    if os.path.isfile(lf_path):
        with open(lf_path, encoding="utf-8", errors="replace") as f:
            source = f.read()
    return Artifact(task_id, status, larm, source, manifest, path)
