"""The typed argument sets of the library, declared once with pydantic: each params.yaml section
(:mod:`pipeline.args.sections`), the network's :class:`~pipeline.args.model.ModelArgs` and the
generator's :class:`~pipeline.args.synth.SynthConfig`. Torch- and numpy-free, so every stage
(``prepare`` too) can import them cheaply; ``pph.config`` reads the files into them.
"""
