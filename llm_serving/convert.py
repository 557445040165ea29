"""GGUF -> Hugging Face folder for a registry model, from the command line.

``python -m llm_serving.convert smollm2-135m [OUT_DIR]`` dequantises the registry model's GGUF
with transformers (needs the ``gguf`` package) and writes a folder vLLM can load (default: in
the cache); nothing is downloaded.
"""

from __future__ import annotations

import sys

from .files import cached_hf, gguf_to_hf
from .registry import get_model, resolve_model_file


def converted(model_name: str, dtype: str = "bfloat16") -> str:
    """The HF folder of a registry model's GGUF, converted into the cache on first use."""
    return cached_hf(resolve_model_file(get_model(model_name).model), dtype)


if __name__ == "__main__":  # pragma: no cover - thin CLI
    name = sys.argv[1] if len(sys.argv) > 1 else "smollm2-135m"
    print(gguf_to_hf(resolve_model_file(get_model(name).model), sys.argv[2])
          if len(sys.argv) > 2 else converted(name))
