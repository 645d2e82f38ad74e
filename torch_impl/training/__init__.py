"""Training, evaluation and prediction for the production model (issue 8: in progress)."""
