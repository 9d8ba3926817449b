"""``taskctl tree CONFIG``: load a task tree, print it, optionally write Graphviz DOT."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any

from taskctl.core.errors import shown

EPILOG = """examples:
  taskctl tree configs/gear_assembly.yaml
  taskctl tree configs/tasks/gear_assembly.yaml --set Grasp.force=30 --svg tree.svg
  taskctl tree --behaviours
"""


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "tree", help="print a task tree (and write it as Graphviz DOT); list the behaviours",
        description="Load a task file (key `tree:`) or the task file a run config names (key `task:`), "
                    "check it against the behaviour registry and print it with each leaf's parameters "
                    "(in the units a task file states them). --behaviours lists every behaviour with its "
                    "parameters (type, unit, range, default) and the blackboard keys it reads and writes; "
                    "docs/task-files.md is the same reference.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("config", type=Path, nargs="?", help="task file or run config (YAML)")
    p.add_argument("--dot", type=Path, metavar="FILE", help="also write the tree as Graphviz DOT to FILE")
    p.add_argument("--svg", type=Path, metavar="FILE",
                   help="also write the tree as an SVG picture to FILE (needs no Graphviz: opens in a browser)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME.KEY=VALUE",
                   help="set a parameter on every node called NAME, e.g. --set Grasp.force=30 (repeatable)")
    p.add_argument("--behaviours", action="store_true", help="list the registered behaviours and exit")
    p.add_argument("--markdown", action="store_true",
                   help="with --behaviours: the reference tables of docs/task-files.md")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from behaviors.registry import param_docs
    from taskctl.bt.display import legend, static_rows, to_dot, tree_lines, tree_svg
    from taskctl.bt.grammar import behaviours_text, reference_markdown
    from taskctl.bt.loader import load_tree, task_file
    from taskctl.bt.nodes import node_info
    from taskctl.core.errors import ConfigError
    from taskctl.core.io import atomic_write_text, check_output
    from taskctl.ticklog.writer import node_paths

    if args.behaviours:
        sys.stdout.write(reference_markdown() if args.markdown else behaviours_text() + "\n")
        return 0
    if args.config is None:
        raise ConfigError("taskctl tree: give a task file or run config (or --behaviours)")
    if args.dot is not None:
        check_output(args.dot, "--dot")
    if args.svg is not None:
        check_output(args.svg, "--svg")
    path = task_file(args.config)
    root = load_tree(path, args.overrides)
    print("\n".join(tree_lines(static_rows(root))))
    print(legend(statuses=False))
    rows = []
    for node_path, node in node_paths(root):
        info = node_info(node)
        if info is not None and not node.children:
            params = []
            for d in param_docs(type(info.params)):
                key, value = dataclasses.replace(d, default=getattr(info.params, d.name), required=False).yaml
                params.append(f"{key}={_num(value)}")
            rows.append(f"  {node_path}: {info.type}" + (" " + ", ".join(params) if params else ""))
    if rows:
        print("leaf parameters (as a task file states them: _mm in mm, _deg in degrees, others SI):")
        print("\n".join(rows))
    if args.dot is not None:
        atomic_write_text(args.dot, to_dot(root))
        print(f"wrote {shown(args.dot)}")
    if args.svg is not None:
        atomic_write_text(args.svg, tree_svg(static_rows(root)))
        print(f"wrote {shown(args.svg)}")
    return 0


def _num(v: Any) -> str:
    """A value without float noise (``0.0036000000000000003`` -> ``0.0036``)."""
    if isinstance(v, float):
        return repr(float(f"{v:.9g}"))
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_num(x) for x in v) + "]"
    return repr(v)
