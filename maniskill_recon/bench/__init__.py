"""Benchmarks: planning suites and env throughput, written to ``leaderboard/`` with provenance."""
