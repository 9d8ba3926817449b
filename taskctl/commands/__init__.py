"""CLI verbs. Each module defines ``register(subparsers)``; it sets ``func(args) -> int``."""
