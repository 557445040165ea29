import atexit
import os
import shutil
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

# pytest-xdist's workers start with COLUMNS=80, which rich reads once, when the CLI's console
# is made: tests that give the CLI a wider COLUMNS would see tables wrapped at 80 there only.
if os.environ.get("PYTEST_XDIST_WORKER"):
    os.environ.pop("COLUMNS", None)
    os.environ.pop("LINES", None)

PAPER = Path(__file__).parents[1] / "tasksets" / "paper"  # the paper's printed machines
PAPER_MACHINES = sorted(p.stem for p in PAPER.glob("*.rm"))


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
