"""cnr: collaborative human-robot target search (command line, replay, benchmarks)."""
