"""The benchmarks, `./clseg bench NAME` (it runs `python -m benchmarks.bench_NAME` in the repository root).
Kept out of the installed package: they are measurements of it, not part of it. `graph_probe` and
`spinning` are what the node-graph benchmarks share."""
