"""One module per ``groundstation`` subcommand.

Each module defines ``register(subparsers)``, which adds its parser and sets
``func(args) -> int`` as the handler. The CLI's list of modules is in
:mod:`groundstation.cli`.
"""
