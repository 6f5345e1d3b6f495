"""Command-line tools of clseg: the `./clseg` subcommands, the graph launcher, benchmarks."""
