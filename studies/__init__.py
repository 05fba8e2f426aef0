"""studies: analysis, study definitions, the runner, figures and the `vibro` command line."""
