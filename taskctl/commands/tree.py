"""``taskctl tree CONFIG``: load a task tree, print it, optionally write Graphviz DOT."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

from taskctl import config


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "tree", help="print a task tree (and write it as Graphviz DOT)",
        description="Load a task file (key `tree:`) or the task file a run config names (key `task:`), "
                    "check it against the behaviour registry and print it.",
    )
    p.add_argument("config", type=Path, nargs="?", help="task file or run config (YAML)")
    p.add_argument("--dot", type=Path, metavar="FILE", help="also write the tree as Graphviz DOT to FILE")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME.KEY=VALUE",
                   help="set a parameter on every node called NAME, e.g. --set Grasp.force_n=30 (repeatable)")
    p.add_argument("--behaviours", action="store_true", help="list the registered behaviours and exit")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from behaviors.registry import load_all
    from taskctl.display import describe_tree, to_dot
    from taskctl.errors import ConfigError
    from taskctl.io import atomic_write_text, check_output
    from taskctl.tree import load_tree, node_info, task_file
    from taskctl.treelog import node_paths

    if args.behaviours:
        registry = load_all()
        width = max((len(n) for n in registry), default=0)
        for name in sorted(registry):
            spec = registry[name]
            keys = ", ".join(f.name for f in dataclasses.fields(spec.params))
            print(f"{name.ljust(width)}  {spec.doc}" + (f"  [{keys}]" if keys else ""))
        return 0
    if args.config is None:
        raise ConfigError("taskctl tree: give a task file or run config (or --behaviours)")
    if args.dot is not None:
        check_output(args.dot, "--dot")
    path = task_file(args.config)
    root = load_tree(path, args.overrides)
    print(describe_tree(root, show_status=False), end="")
    rows = []
    for node_path, node in node_paths(root):
        info = node_info(node)
        if info is not None and not node.children:
            params = config.to_dict(info.params)
            rows.append(f"  {node_path}: {info.type}"
                        + (" " + ", ".join(f"{k}={v!r}" for k, v in params.items()) if params else ""))
    if rows:
        print("leaf parameters (SI units):")
        print("\n".join(rows))
    if args.dot is not None:
        atomic_write_text(args.dot, to_dot(root))
        print(f"wrote {args.dot}")
    return 0

