"""Benchmarks: plain scripts that print their figures (`python bench/<name>_bench.py --quick`)."""
