"""Task-set registry: YAML task definitions with train/held-out splits and XLand ruleset files.

Filled by the task-set issue; the package exists now so that the layout of DESIGN.md is installed
from the first commit.
"""
