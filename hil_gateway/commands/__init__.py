"""One module per `hil-gateway` sub-command (HELP, add_arguments, run); cli.py registers them.

``plant_side`` (the demo's plant-side process, ``python -m hil_gateway.commands.plant_side``) is not one.
"""
