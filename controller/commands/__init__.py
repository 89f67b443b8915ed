"""One module per platformd subcommand: add_arguments(parser) and run(args) -> exit code."""
