"""Thin DVC stage modules: parse configuration, read inputs, call the library, write outputs."""
