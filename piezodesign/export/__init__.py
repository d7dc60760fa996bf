"""Code generated from a controller artefact: :mod:`piezodesign.export.c` (C99)."""
