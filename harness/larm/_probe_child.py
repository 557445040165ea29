"""The probe's child process (see :func:`harness.larm.labeling.probe`); not for direct use.

argv: modules to import before reading stdin (the policy's numeric modules).
stdin: a pickled list of function names, a newline, then the pickled payload (from the parent,
trusted): a probe (functions called on samples) or, with ``"kind": "trace"``, JAX functions
traced and exported. stdout: one JSON object per line, ``{"start": name}`` before each
function, then ``{"done": name, ...}`` or ``{"fail": name, "kind": ..., ...}``. Limits are
set before any model-written code runs: no file may grow (RLIMIT_FSIZE 0), CPU and address
space are capped, each call has a CPU-time alarm, and recursion is shallow.
"""

import json
import pickle
import resource
import signal
import sys
import traceback


class _CallTimeout(BaseException):
    """Raised by the alarm; a BaseException so that model code cannot catch it by accident."""


def _emit(**record):
    sys.stdout.write(json.dumps(record) + "\n")
    sys.stdout.flush()


def _vm_bytes() -> int | None:
    """The process's address space now; None where /proc is missing (macOS), where the
    memory cap is then not set (RLIMIT_AS is not enforced there anyway)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmSize:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def _model_line(tb) -> int | None:
    line = None
    for frame in traceback.extract_tb(tb):
        if frame.filename == "<labeling>":
            line = frame.lineno
    return line


def main() -> None:
    # Modules named on the command line are imported before the job arrives: a spare child
    # waits with them loaded (harness.larm.labeling._WarmChild).
    import importlib
    for module in sys.argv[1:]:
        importlib.import_module(module)
    from harness.larm import labeling  # noqa: F401 - warm too
    names, payload = _split(sys.stdin.buffer.read())
    job = pickle.loads(payload)
    if job.get("kind") == "trace":
        return _trace(names, job)
    from harness.larm.labeling import _build_namespace, check_source, is_boolean
    from harness.larm.sandbox import SandboxViolation

    policy, limits = job["policy"], job["limits"]
    tree, checked, _ = check_source(job["source"], policy)
    namespace = _build_namespace({n: checked[n] for n in names if n in checked}, tree, policy)
    snapshots = [pickle.dumps(s) for s in job.pop("samples")]
    _confine(limits, 150)
    for name in names:
        _emit(start=name)
        fn, values, failure = namespace.get(name), set(), None
        answers: list[bool] = []
        for i, snapshot in enumerate(snapshots):
            args = pickle.loads(snapshot)  # a fresh copy: no call sees another's mutation
            signal.setitimer(signal.ITIMER_PROF, limits.call_seconds)
            try:
                value = fn(*args)
                signal.setitimer(signal.ITIMER_PROF, 0)
            except _CallTimeout:
                failure = dict(kind="timeout",
                               detail=f"no answer within {limits.call_seconds}s of CPU")
            except MemoryError:
                signal.setitimer(signal.ITIMER_PROF, 0)
                failure = dict(kind="memory", detail=f"exceeded {limits.memory_mb} MB")
            except SandboxViolation as e:
                signal.setitimer(signal.ITIMER_PROF, 0)
                failure = dict(kind="forbidden", detail=str(e)[:300],
                               line=_model_line(e.__traceback__))
            except RecursionError as e:
                signal.setitimer(signal.ITIMER_PROF, 0)
                failure = dict(kind="exception", detail=f"RecursionError: {e}",
                               line=_model_line(e.__traceback__))
            except BaseException as e:  # noqa: BLE001 - everything model code can raise
                signal.setitimer(signal.ITIMER_PROF, 0)
                failure = dict(kind="exception", detail=f"{type(e).__name__}: {str(e)[:300]}",
                               line=_model_line(e.__traceback__))
            else:
                if not is_boolean(value, policy):
                    failure = dict(kind="non-bool", detail=f"returned {type(value).__name__} "
                                   f"({repr(value)[:80]}); labeling functions return True or False")
                elif pickle.dumps(args) != snapshots[i]:
                    failure = dict(kind="mutation", detail="the input was changed by the call")
                else:
                    values.add(bool(value))
                    answers.append(bool(value))
            if failure:
                _emit(fail=name, sample=i, **failure)
                break
        else:
            _emit(done=name, constant=(values.pop() if len(values) == 1 else None),
                  values=answers)


def _confine(limits, stack: int) -> None:
    """The limits, set before any model-written code runs: no file may grow, CPU and address
    space are capped, recursion is shallow, and SIGPROF (CPU time, not wall clock: a function
    must not fail because the machine is busy; a hang inside one C call is the parent's to
    cut) interrupts a call that runs past ``limits.call_seconds``."""
    resource.setrlimit(resource.RLIMIT_FSIZE, (0, 0))
    resource.setrlimit(resource.RLIMIT_CPU, (limits.cpu_seconds, limits.cpu_seconds + 1))
    vm = _vm_bytes()
    if vm is not None:
        cap = vm + limits.memory_mb * 2**20
        resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    sys.setrecursionlimit(len(traceback.extract_stack()) + stack)

    def alarm(signum, frame):
        raise _CallTimeout()

    signal.signal(signal.SIGPROF, alarm)


def _trace(names, job) -> None:
    """Trace each job's ``_lifted`` under the limits and answer its ``jax.export``
    serialization (base64), so that the parent runs the computation without running the
    Python that built it (:func:`harness.larm.labeling.trace_in_child`)."""
    import ast
    import base64

    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax import export

    from harness.larm.sandbox import compile_guarded

    policy, limits, shape = job["policy"], job["limits"], job["state_shape"]
    leaves, treedef = jax.tree.flatten(shape)
    jobs = {j["name"]: j for j in job["jobs"]}
    _confine(limits, 400)  # JAX's own tracing recurses deeper than a probe call
    for name in names:
        _emit(start=name)
        spec = jobs[name]
        signal.setitimer(signal.ITIMER_PROF, limits.call_seconds)
        try:
            ns = policy.namespace()
            exec(compile_guarded(ast.parse(spec["code"])), ns)  # noqa: S102 - checked, guarded
            fn = ns["_lifted"]
            out = jax.eval_shape(fn, shape, jax.ShapeDtypeStruct((spec["consts"],), np.int32))
            dims, dtype = getattr(out, "shape", ()), getattr(out, "dtype", None)
            if dims != () or (dtype is not None and dtype != bool):  # noqa: E721 (a numpy dtype)
                _emit(fail=name, kind="shape", detail=f"returns {dtype or type(out).__name__}"
                      f"{list(dims)}, not one boolean")
                continue

            def batched(arrays, k, fn=fn):
                states = jax.tree.unflatten(treedef, arrays)
                return jax.vmap(lambda s, c: jnp.asarray(fn(s, c), bool))(states, k)

            rows = spec["rows"]
            exported = export.export(jax.jit(batched), platforms=job["platforms"])(
                [jax.ShapeDtypeStruct((rows, *x.shape), x.dtype) for x in leaves],
                jax.ShapeDtypeStruct((rows, spec["consts"]), np.int32))
            data = exported.serialize()
        except _CallTimeout:
            _emit(fail=name, kind="timeout",
                  detail=f"tracing took more than {limits.call_seconds}s of CPU")
        except MemoryError:
            _emit(fail=name, kind="memory",
                  detail=f"tracing ran past its memory limit ({limits.memory_mb} MB)")
        except BaseException as e:  # noqa: BLE001 - everything model code can raise
            first = str(e).splitlines()[0] if str(e) else ""
            _emit(fail=name, kind="trace", detail=f"{type(e).__name__}: {first[:300]}")
        else:
            _emit(done=name, exported=base64.b64encode(bytes(data)).decode("ascii"))
        finally:
            signal.setitimer(signal.ITIMER_PROF, 0)


def _split(raw: bytes):
    import io
    stream = io.BytesIO(raw)
    names = pickle.load(stream)
    assert stream.read(1) == b"\n"
    return names, stream.read()


if __name__ == "__main__":
    main()
