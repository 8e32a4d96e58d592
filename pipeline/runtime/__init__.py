"""Run-time services: distributed execution, atomic writes, pinned CPU numerics."""
