from pathlib import Path

import pytest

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
