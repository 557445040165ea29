"""The default embedder is the real all-MiniLM-L6-v2 from its PyPI package, offline."""

import numpy as np
import pytest

from harness.larm.embeddings import (
    EmbedderError,
    SentenceTransformerEmbedder,
    instruction_embeddings,
    resolve_model_path,
)
from harness.larm.synthetic import chain_larm


def test_default_model_embeds_in_384_dimensions_and_caches(embedder):
    first = embedder.embed(["Pick up the blue key", "Open the red door", "Pick up the blue key"])
    assert first.shape == (3, 384) and first.dtype == np.float32
    assert np.allclose(first[0], first[2])
    size = embedder.cache_size
    again = embedder.embed(["Open the red door"])
    assert embedder.cache_size == size and np.allclose(again[0], first[1])
    assert np.allclose(np.linalg.norm(first, axis=1), 1, atol=1e-5)


def test_similar_instructions_are_closer(embedder):
    blue, red, door = embedder.embed(["pick up a blue key", "pick up a red key",
                                      "go to the green goal square"])
    assert blue @ red > blue @ door


def test_instruction_table_follows_compiled_state_order(embedder):
    larm = chain_larm(3)
    z = instruction_embeddings(larm, embedder)
    assert z.shape == (3, 384)
    assert np.allclose(z[1], embedder.embed([larm.instructions["u1"]])[0])
    with pytest.raises(EmbedderError, match="u2"):
        instruction_embeddings(larm.with_instructions({"u0": "a", "u1": "b"}), embedder)


def test_models_by_path_work_and_hub_names_are_refused_clearly():
    path = resolve_model_path("all-MiniLM-L6-v2")
    by_path = SentenceTransformerEmbedder(path)
    assert by_path.dim == 384
    with pytest.raises(EmbedderError, match="neither a local folder nor in the local"):
        resolve_model_path("some-org/some-model-that-needs-the-hub")


def test_models_by_name_come_from_the_local_cache_offline(tmp_path, monkeypatch):
    # Lay out a Hugging Face cache entry by hand (what a past download leaves behind), then ask
    # for the model by its hub name: it must load from there, with the network off.
    import shutil

    commit = "0" * 40
    entry = tmp_path / "hub" / "models--example--minilm-copy"
    shutil.copytree(resolve_model_path("all-MiniLM-L6-v2"), entry / "snapshots" / commit)
    (entry / "refs").mkdir()
    (entry / "refs" / "main").write_text(commit)
    import huggingface_hub.constants

    # the cache location is read once at import, so set the module's value as well
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_CACHE", str(tmp_path / "hub"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    assert resolve_model_path("example/minilm-copy").endswith(commit)
    by_name = SentenceTransformerEmbedder("example/minilm-copy")
    assert by_name.embed(["open the door"]).shape == (1, 384)
