"""Foundation-model backends behind one interface: vLLM engines in Ray actors, any
OpenAI-compatible server, an embedded CPU model (transformers with llguidance; llama.cpp as an
extra), and a replay of recorded answers.

Example:
    >>> from llm_serving import ReplayBackend, chat
    >>> backend = ReplayBackend(["NO CHANGES NEEDED"])
    >>> backend.generate([chat(("user", "Review this."), max_tokens=8)])[0].text
    'NO CHANGES NEEDED'
"""

from .base import Backend, Completion, Constraint, FMError, Request, chat, complete
from .registry import ModelSpec, get_model, load_registry, make_backend
from .replay import ReplayBackend

__all__ = ["Backend", "Completion", "Constraint", "FMError", "ModelSpec", "ReplayBackend",
           "Request", "chat", "complete", "get_model", "load_registry", "make_backend"]
