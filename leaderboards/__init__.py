"""MLflow-backed leaderboards: record schema, submission, ranking. Filled by the evaluation issue."""
