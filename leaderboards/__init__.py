"""MLflow-backed leaderboards: the record schema, entries, ranking and rendering, submission."""
