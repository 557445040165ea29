"""Where a model's files are: a path, a GGUF inside an installed package, one assembled from a
chunked package, and the Hugging Face folder a GGUF converts to (once, into the cache) for
engines that read GGUF slowly or not at all: the embedded backend (transformers dequantizes
GGUF in Python, tens of seconds for a 135M model, but loads the folder in seconds) and vLLM
on CPU (docs/facts.md)."""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import os
import shutil
from pathlib import Path

from .base import FMError


def cache_dir() -> str:
    return os.environ.get("ARMFM_CACHE", os.path.expanduser("~/.cache/armfm-harness"))


def resolve_model_file(model: str) -> str:
    """A local file for ``model``: a path, ``pypi:PACKAGE/FILE`` or ``assemble:PACKAGE``.
    Packages are located without importing them."""
    if model.startswith("pypi:"):
        package, _, rel = model[5:].partition("/")
        return os.path.join(_package_dir(package, model), rel)
    if model.startswith("assemble:"):
        package = model[9:]
        _package_dir(package, model)
        target = os.path.join(cache_dir(), f"{package}.gguf")
        if not os.path.isfile(target):
            os.makedirs(cache_dir(), exist_ok=True)
            tmp = f"{target}.{os.getpid()}.part"
            importlib.import_module(package).assemble(tmp)
            os.replace(tmp, target)  # atomic: concurrent workers never see half a file
        return target
    return os.path.expanduser(model)


def _package_dir(package: str, model: str) -> str:
    spec = importlib.util.find_spec(package)
    if spec is None or not spec.submodule_search_locations:
        raise FMError(f"model {model}: package {package} is not installed (the README's set-up "
                      "line installs the shipped models)")
    return list(spec.submodule_search_locations)[0]


def gguf_to_hf(gguf_path: str, out_dir: str, dtype: str = "bfloat16") -> str:
    """Write ``out_dir`` (config, weights, tokenizer with its chat template) once; returns it."""
    # Local files only: the folder's loaders (here and in its users) never reach for a hub.
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    if os.path.isfile(os.path.join(out_dir, "config.json")):
        return out_dir
    try:
        import torch
        from transformers import AutoModelForCausalLM, AutoTokenizer
    except ImportError as e:
        raise FMError(f"converting {gguf_path} needs transformers and torch") from e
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
    try:
        os.replace(tmp, out_dir)  # atomic: a concurrent worker sees all of it or nothing
    except OSError:  # another worker converted it first
        shutil.rmtree(tmp, ignore_errors=True)
    return out_dir


def cached_hf(gguf_path: str, dtype: str = "bfloat16") -> str:
    """The HF folder of the GGUF file at ``gguf_path``, converted into the cache on first use
    (named by the file's path, size and time, so a changed file is converted again)."""
    import transformers

    if not os.path.isfile(gguf_path):
        raise FMError(f"no GGUF file at {gguf_path}")
    stat = os.stat(gguf_path)
    key = hashlib.sha256(f"{os.path.abspath(gguf_path)}|{stat.st_size}|{stat.st_mtime_ns}|"
                         f"{transformers.__version__}".encode()).hexdigest()[:12]
    return gguf_to_hf(gguf_path, os.path.join(cache_dir(), "hf",
                                              f"{Path(gguf_path).stem}-{key}-{dtype}"), dtype)
