"""Training with RLlib: encoders and catalogs for the product-MDP observation (more to come)."""
