"""Command-line tools of clseg: the `./clseg` subcommands, the graph launcher, the evaluation (eval/).
The benchmarks are not installed: they are in the top-level benchmarks/."""
