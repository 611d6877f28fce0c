"""`make bench`: every `bench_*.py` module's rows, printed as one table."""
