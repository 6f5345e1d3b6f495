"""What every clseg node process shares (`node`: parameter declaration from the tables, the pipeline
publisher, the `main()` pattern)."""
