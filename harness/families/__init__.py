"""The environment families, one module each; :func:`get` gives the registered object.

Adding a family is one module here (a :class:`Family` subclass, registered) plus a task-set
YAML that names it; docs/layout.md's "Adding a family" walks through it.
"""

from .base import (Family, FamilyError, FileTasks, TaskReader, all_families, for_env_id, get,
                   label_samples, names, register, trace_diagnostics)
from . import minigrid, xland, metaworld, craftax  # noqa: E402,F401 - registration order is prompt order

__all__ = ["Family", "FamilyError", "FileTasks", "TaskReader", "all_families", "for_env_id",
           "get", "label_samples", "names", "register", "trace_diagnostics"]
