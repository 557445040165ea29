"""The model registry (``models.yaml`` beside this file, plus the user's files): what each FM
name means, and how to build its backend."""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Iterable

import yaml

from .base import FMError
from .files import resolve_model_file

HERE = os.path.dirname(os.path.abspath(__file__))
BACKENDS = ("embedded", "llama.cpp", "vllm", "openai", "replay", "reference")
LOCAL_FILE = ("embedded", "llama.cpp", "replay")  # backends whose model is a file here
ENV_VAR = "ARMFM_MODELS"


@dataclass(frozen=True)
class ModelSpec:
    name: str
    backend: str
    family: str
    params_b: float
    model: str = ""
    chat_template: str | None = "model"
    base_url: str | None = None
    flavour: str = "plain"
    api_key_env: str | None = None  # the name of the variable holding the key, never the key
    num_gpus: float = 0
    tensor_parallel_size: int = 1
    replicas: int = 1
    n_ctx: int = 8192
    engine_kwargs: dict[str, Any] = field(default_factory=dict)
    where: str = ""

    def record(self) -> dict[str, Any]:
        """What a manifest or a leaderboard keeps of this model."""
        return {k: v for k, v in asdict(self).items() if k not in ("where", "api_key_env")}


def _spec(name: str, entry: Any, where: str) -> ModelSpec:
    if not isinstance(entry, dict):
        raise FMError(f"{where}: model {name}: expected a mapping, got {type(entry).__name__}")
    known = {f.name for f in fields(ModelSpec)} - {"name", "where"}
    unknown = set(entry) - known
    if unknown:
        raise FMError(f"{where}: model {name}: unknown keys {sorted(unknown)}; known: "
                      f"{sorted(known)}")
    for key in ("backend", "family", "params_b"):
        if key not in entry:
            raise FMError(f"{where}: model {name}: missing {key!r}")
    if entry["backend"] not in BACKENDS:
        raise FMError(f"{where}: model {name}: backend {entry['backend']!r}; use "
                      f"{', '.join(BACKENDS)}")
    if entry["backend"] == "openai" and not entry.get("base_url"):
        raise FMError(f"{where}: model {name}: an openai backend needs base_url")
    if entry["backend"] in (*LOCAL_FILE, "vllm", "openai") and not entry.get("model"):
        raise FMError(f"{where}: model {name}: missing 'model'")
    model = str(entry.get("model", ""))
    if (entry["backend"] in LOCAL_FILE and ":" not in model
            and not os.path.isabs(os.path.expanduser(model))):
        entry = {**entry, "model": os.path.join(os.path.dirname(os.path.abspath(where)), model)}
    try:
        return ModelSpec(name=name, where=where, **entry)
    except TypeError as e:
        raise FMError(f"{where}: model {name}: {e}") from None


def load_registry(extra: Iterable[str] = ()) -> dict[str, ModelSpec]:
    """The shipped registry, then ``$ARMFM_MODELS`` (``:``-separated files), then ``extra``."""
    paths = [os.path.join(HERE, "models.yaml")]
    paths += [p for p in os.environ.get(ENV_VAR, "").split(os.pathsep) if p]
    paths += list(extra)
    out: dict[str, ModelSpec] = {}
    for path in paths:
        try:
            with open(path, encoding="utf-8") as f:
                data = yaml.safe_load(f) or {}
        except OSError as e:
            raise FMError(f"{path}: cannot read the model registry ({e.strerror})") from None
        except yaml.YAMLError as e:
            raise FMError(f"{path}: not valid YAML: {e}") from None
        if not isinstance(data, dict):
            raise FMError(f"{path}: expected a mapping of model names")
        for name, entry in data.items():
            out[str(name)] = _spec(str(name), entry, path)
    return out


def get_model(name: str, extra: Iterable[str] = ()) -> ModelSpec:
    registry = load_registry(extra)
    if name not in registry:
        raise FMError(f"unknown FM {name!r}; registered: {', '.join(sorted(registry))} "
                      f"(add one with --models FILE or ${ENV_VAR})")
    return registry[name]


def make_backend(spec: ModelSpec, seed: int = 0, threads: int | None = None):
    """The backend for ``spec`` in this process (the generation pool calls this inside its
    Ray actors); ``threads`` caps an embedded model's CPU threads."""
    template = None if spec.chat_template in (None, "model") else spec.chat_template
    if spec.backend == "embedded":
        from .embedded import EmbeddedBackend
        return EmbeddedBackend(resolve_model_file(spec.model), n_ctx=spec.n_ctx,
                               chat_template=template, seed=seed, n_threads=threads)
    if spec.backend == "llama.cpp":  # the [llamacpp] extra
        from .llamacpp import LlamaCppBackend
        return LlamaCppBackend(resolve_model_file(spec.model), n_ctx=spec.n_ctx,
                               chat_format=template, seed=seed, n_threads=threads)
    if spec.backend == "openai":
        from .openai_compat import OpenAIBackend
        key = os.environ.get(spec.api_key_env, "") if spec.api_key_env else "EMPTY"
        return OpenAIBackend(spec.base_url, spec.model, api_key=key or "EMPTY",
                             flavour=spec.flavour)
    if spec.backend == "vllm":
        from .vllm_engine import VLLMBackend
        kwargs = dict(spec.engine_kwargs)
        kwargs.setdefault("max_model_len", spec.n_ctx)
        return VLLMBackend(spec.model, tensor_parallel_size=spec.tensor_parallel_size,
                           seed=seed, chat_template=template, **kwargs)
    if spec.backend == "replay":
        from .replay import ReplayBackend
        try:
            return ReplayBackend.from_file(spec.model)
        except (OSError, ValueError) as e:
            raise FMError(f"model {spec.name}: cannot read the answers to replay from "
                          f"{spec.model}: {e}") from None
    raise FMError(f"model {spec.name}: backend {spec.backend} has no FM to serve")
