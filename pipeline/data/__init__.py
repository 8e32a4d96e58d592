"""Datasets: the prepared Parquet schema, its readers/writers, and the labeled split."""
