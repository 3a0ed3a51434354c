"""Benchmarks (``semcorr bench ...``)."""
