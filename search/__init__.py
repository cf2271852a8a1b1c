"""Optuna objective, study runner and Parquet store."""
