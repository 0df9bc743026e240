"""Studies, benchmarks and the command-line interface of escortopt."""
