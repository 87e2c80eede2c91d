"""One module per ``swarm-study`` subcommand; each exposes ``register(subparsers)``.

A command module sets ``func`` on its parser with ``set_defaults(func=...)``; the function takes
the parsed ``argparse.Namespace`` and returns the process exit code.
"""

# Subcommand modules, in the order ``swarm-study --help`` lists them.
COMMANDS = ["simulate", "course", "metrics", "analyze", "render", "demo", "gui", "devices"]
