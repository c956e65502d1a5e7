"""Benchmarks that print figures (run through ``adp-ti bench ...``); never timed tests."""
