"""Benchmarks that span the stages of the data flow (`python -m vlaos_core bench learn`)."""
