"""GGUF -> Hugging Face folder, for engines that cannot read GGUF (vLLM on CPU, docs/facts.md).

``python -m llm_serving.convert smollm2-135m OUT_DIR`` dequantises the registry model's GGUF
with transformers (needs the ``gguf`` package) and writes a folder vLLM can load; nothing is
downloaded.
"""

from __future__ import annotations

import os
import sys

from .base import FMError
from .registry import cache_dir, get_model, resolve_model_file


def gguf_to_hf(gguf_path: str, out_dir: str, dtype: str = "bfloat16") -> str:
    """Write ``out_dir`` (config, weights, tokenizer with its chat template) once; returns it."""
    if os.path.isfile(os.path.join(out_dir, "config.json")):
        return out_dir
    try:
        import torch
        from transformers import AutoModelForCausalLM, AutoTokenizer
    except ImportError as e:
        raise FMError(f"converting {gguf_path} needs transformers and torch") from e
    os.environ.setdefault("HF_HUB_OFFLINE", "1")  # a local GGUF: nothing to fetch
    folder, name = os.path.split(os.path.abspath(gguf_path))
    tmp = f"{out_dir}.tmp-{os.getpid()}"
    try:
        tokenizer = AutoTokenizer.from_pretrained(folder, gguf_file=name)
        model = AutoModelForCausalLM.from_pretrained(folder, gguf_file=name,
                                                     torch_dtype=getattr(torch, dtype))
    except Exception as e:  # noqa: BLE001 - transformers' GGUF reader raises many kinds
        raise FMError(f"{gguf_path}: transformers cannot read this GGUF: {e}") from None
    # Loading dequantises the weights but keeps a GGUF quantisation tag that save_pretrained
    # refuses: rebuild a plain model from the config and the dequantised weights.
    config = model.config
    if hasattr(config, "quantization_config"):
        del config.quantization_config
    plain = AutoModelForCausalLM.from_config(config, torch_dtype=getattr(torch, dtype))
    plain.load_state_dict(model.state_dict())
    plain.save_pretrained(tmp)
    tokenizer.save_pretrained(tmp)
    os.replace(tmp, out_dir)
    return out_dir


def converted(model_name: str, dtype: str = "bfloat16") -> str:
    """The HF folder of a registry model's GGUF, converted into the cache on first use."""
    spec = get_model(model_name)
    return gguf_to_hf(resolve_model_file(spec.model),
                      os.path.join(cache_dir(), f"{model_name}-hf-{dtype}"), dtype)


if __name__ == "__main__":  # pragma: no cover - thin CLI
    name = sys.argv[1] if len(sys.argv) > 1 else "smollm2-135m"
    print(gguf_to_hf(resolve_model_file(get_model(name).model), sys.argv[2])
          if len(sys.argv) > 2 else converted(name))
