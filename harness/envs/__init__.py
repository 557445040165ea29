"""Environments: product-MDP wrappers and the families (MiniGrid, XLand-MiniGrid, Meta-World)."""
