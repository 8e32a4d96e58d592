"""Benchmarks: fast paths timed beside their references."""
