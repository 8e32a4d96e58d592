"""The ``pph`` application: configuration, shared options, the command line and its tools."""
