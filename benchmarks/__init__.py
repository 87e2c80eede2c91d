"""Benchmarks for ``make bench``: each module prints its figures and the ratio to its bar."""
