import atexit
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

import pytest

# One JAX compilation cache for the session: the test processes, their `harness` subprocesses
# and Ray workers all compile the same XLand and Craftax steps, and JAX can keep each compiled
# program on disk. It starts empty every session (nothing carries over between runs).
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="harness-jax-cache-")
    atexit.register(shutil.rmtree, os.environ["JAX_COMPILATION_CACHE_DIR"], True)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.3")

# pytest-xdist's workers share the cores: each worker's torch (and what it starts: a `harness`
# command, Ray's workers, an embedded model) takes one thread per share, or their OpenMP pools
# oversubscribe the cores and spin against each other. Four heavy test files on two workers
# took 704 s with torch's default threads, 353 s with one thread each, and 420 s with each
# worker pinned to a core instead (a worker alone at the end could not use the idle one).
if os.environ.get("PYTEST_XDIST_WORKER"):
    _workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    os.environ.setdefault("OMP_NUM_THREADS", str(max(1, (os.cpu_count() or 1) // _workers)))
    if "torch" in sys.modules:  # a plugin imported it before it could read the variable
        sys.modules["torch"].set_num_threads(int(os.environ["OMP_NUM_THREADS"]))

# pytest-xdist's workers start with COLUMNS=80, which rich reads once, when the CLI's console
# is made: tests that give the CLI a wider COLUMNS would see tables wrapped at 80 there only.
if os.environ.get("PYTEST_XDIST_WORKER"):
    os.environ.pop("COLUMNS", None)
    os.environ.pop("LINES", None)

PAPER = Path(__file__).parents[1] / "tasksets" / "paper"  # the paper's printed machines
DURATIONS = Path(__file__).parent / "durations.json"  # scripts/ci_phases.py --junit keeps it


def pytest_collection_modifyitems(config, items):
    """The heaviest test files first, by their measured seconds (tests/durations.json; a file
    not measured yet counts as heaviest). With ``--dist loadfile --no-loadscope-reorder`` the
    workers take whole files in this order; taken in xdist's own order (most tests first), the
    2-node sweep's file started last and ran alone for four minutes. The sort is stable, so a
    file's tests stay together and in their order."""
    if not DURATIONS.is_file():
        return
    seconds = json.loads(DURATIONS.read_text())["files"]
    items.sort(key=lambda item: -seconds.get(item.nodeid.split("::")[0], float("inf")))
PAPER_MACHINES = sorted(p.stem for p in PAPER.glob("*.rm"))


@pytest.fixture(autouse=True, scope="module")
def no_ray_left_behind():
    """Each test file starts with no Ray connection from the file before it: files run in
    their measured order, so any file may follow any other on a worker."""
    yield
    if "ray" in sys.modules and sys.modules["ray"].is_initialized():
        sys.modules["ray"].shutdown()


@pytest.fixture(autouse=True)
def no_tracking_uri_left_behind():
    """mlflow.set_tracking_uri sets $MLFLOW_TRACKING_URI in the process, so a test that
    trained against one store would be every later test's default store: put it back."""
    before = os.environ.get("MLFLOW_TRACKING_URI")
    yield
    if before is None:
        os.environ.pop("MLFLOW_TRACKING_URI", None)
    else:
        os.environ["MLFLOW_TRACKING_URI"] = before


@pytest.fixture(scope="session")
def embedder():
    from harness.larm.embeddings import SentenceTransformerEmbedder

    return SentenceTransformerEmbedder()


@pytest.fixture(scope="module")
def local_ray():
    """A local 2-CPU Ray for the module's tests (training, evaluation), shut down after."""
    import ray
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, ignore_reinit_error=True)
    yield
    ray.shutdown()
