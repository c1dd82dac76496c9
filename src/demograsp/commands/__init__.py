"""CLI sub-command modules, one per stage; each defines `register(subparsers)`."""
