"""Benchmarks of softsmc (``make bench`` runs ``benchmarks/run.py``); not part of the package."""
