"""Benchmarks: fast paths timed beside their references.

Importing the package pins the CPU numerics as every stage command does
(``pipeline.runtime.numerics``), so a benchmark times the kernels the pipeline runs;
``PPH_NUMERICS=native`` lifts it.
"""

from pipeline.runtime.numerics import pin_cpu_numerics

pin_cpu_numerics()
