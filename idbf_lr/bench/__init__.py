"""Throughput benchmarks that always report a baseline measured in the same run (ratios, not timings)."""
