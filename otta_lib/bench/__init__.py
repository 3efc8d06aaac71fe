"""Benchmarks behind ``make bench``; each writes a JSON file under ``data/bench/``."""
