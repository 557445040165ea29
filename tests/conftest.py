from pathlib import Path

import pytest

FIXTURES = Path(__file__).parent / "fixtures"
PAPER = FIXTURES / "paper"
PAPER_MACHINES = sorted(p.stem for p in PAPER.glob("*.rm"))


@pytest.fixture(scope="session")
def embedder():
    from harness.larm.embeddings import SentenceTransformerEmbedder

    return SentenceTransformerEmbedder()
