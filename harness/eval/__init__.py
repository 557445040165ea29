"""Evaluation: rollouts on any split, statistics, LARM correctness, plots."""
