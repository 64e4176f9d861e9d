"""One module per `hil-gateway` sub-command (HELP, add_arguments, run); cli.py registers them."""
