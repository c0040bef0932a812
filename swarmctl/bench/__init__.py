"""Benchmarks behind `swarmctl bench` (they print numbers)."""
