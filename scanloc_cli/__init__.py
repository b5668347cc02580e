"""The ``scanloc`` command-line application (click). Wires formats and pipelines together."""
