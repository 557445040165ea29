"""Task-set registry: YAML task definitions with train/held-out splits and XLand ruleset files.

The package holds the task-set YAML files, the reference machines and the generated XLand
ruleset files (see docs/design.md for the data flow).
"""
