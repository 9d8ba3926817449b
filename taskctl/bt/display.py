"""Views of a tree: the status vocabulary, the compact console, unicode art and Graphviz DOT.

One vocabulary across ``taskctl run``, ``taskctl view`` and the stage table: a node's
outcome is SUCCESS, FAILURE, RUNNING, STOPPED (it was running when the run or a parent
halted it) or NOT RUN, drawn with the symbols py_trees uses (:data:`STATUS_SYMBOL`); node
kinds have their own symbols (:data:`KIND_SYMBOL`). :func:`legend` says both in one line.
"""

from __future__ import annotations

import dataclasses
import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TextIO

import py_trees
from py_trees.common import Status

from taskctl.bt.nodes import node_info, node_kind
from taskctl.core import config
from taskctl.core.errors import shown
from taskctl.ticklog.writer import StatusChange, node_paths

Behaviour = py_trees.behaviour.Behaviour

_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_UNSAFE = re.compile(r"\x1b\[[0-9;]*m|[\x00-\x08\x0b-\x1f\x7f-\x9f\u2028\u2029]")

#: Outcome words and their symbols (py_trees' ✓ ✕ * -, and ■ for a node halted while running).
STATUS_SYMBOL = {"SUCCESS": "✓", "FAILURE": "✕", "RUNNING": "*", "STOPPED": "■", "NOT RUN": "-"}
KIND_SYMBOL = {"sequence": "→", "selector": "?", "parallel": "⇉", "decorator": "◇", "composite": "□", "leaf": "•"}
_ANSI_COLOUR = {"SUCCESS": "32", "FAILURE": "31", "RUNNING": "34", "STOPPED": "33", "NOT RUN": "2"}


def printable(text: str) -> str:
    """``text`` safe to print: control characters but newline, tab and the colour codes this
    module adds escaped (a node name or message cannot clear the screen, plant a link or
    overwrite a line), lone surrogates (from a surrogate-escaped file name) as ``\\udcXX``."""
    return _UNSAFE.sub(lambda m: m.group() if m.group().startswith("\x1b[") else shown(m.group()),
                       text).encode("utf-8", "backslashreplace").decode("utf-8")


def legend(statuses: bool = True) -> str:
    """One line naming the status symbols and the node-kind symbols :func:`tree_lines` prints
    (``statuses=False``: the kinds only, for a tree that has not run)."""
    if not statuses:
        return "nodes: → sequence  ? selector  ⇉ parallel  ◇ decorator  • leaf"
    words = {"STOPPED": "STOPPED (halted while running)"}
    return ("status: " + "  ".join(f"{sym} {words.get(w, w)}" for w, sym in STATUS_SYMBOL.items())
            + " · nodes: → sequence  ? selector  ⇉ parallel  ◇ decorator  • leaf")


def word(status: Status | str, *, was_running: bool = False) -> str:
    """A py_trees status (or a stage record's status) in the vocabulary: INVALID is NOT RUN,
    or STOPPED when the node was RUNNING before it."""
    s = status.value if isinstance(status, Status) else str(status)
    if s == "INVALID":
        return "STOPPED" if was_running else "NOT RUN"
    return s


def paint(text: str, status: str, colour: bool) -> str:
    """``text`` in the status's terminal colour when ``colour`` (a TTY), else unchanged."""
    code = _ANSI_COLOUR.get(status)
    return f"\x1b[{code}m{text}\x1b[0m" if colour and code else text


@dataclass(frozen=True)
class TreeRow:
    """One node of a tree view: depth, kind, name, outcome word and last feedback."""

    depth: int
    kind: str
    name: str
    status: str
    feedback: str = ""
    leaf: bool = True
    guard: bool = False  # a guard condition: SUCCESS / FAILURE read "yes" / "no", uncoloured


def guard_answer(status: str) -> str | None:
    """A guard's outcome as its answer (``yes`` / ``no``), or None for any other status."""
    return {"SUCCESS": "yes", "FAILURE": "no"}.get(status)


def tree_lines(rows: Sequence[TreeRow], *, colour: bool = False, collapse: bool = False) -> list[str]:
    """The tree as indented lines ``→ Name [✓ SUCCESS]  feedback``: the one notation of ``taskctl
    run``, ``view`` and ``tree`` (a row without a status, as ``tree`` prints, has no brackets; its
    feedback is then the node's parameters). With ``collapse`` the subtrees
    that never ran are left out (their parent says ``(1 branch not run)``) and a decorator
    whose one child ended as it did is folded into the child's line (``◇ Retry › • Grasp``)."""
    out: list[str] = []
    hidden_below: int | None = None
    folded = ""
    stack: list[tuple[int, bool]] = []  # (depth, folded) of the ancestors of the current row
    for i, r in enumerate(rows):
        if hidden_below is not None and r.depth > hidden_below:
            continue
        hidden_below = None
        if collapse and r.status == "NOT RUN" and i > 0:
            hidden_below = r.depth
            continue
        while stack and stack[-1][0] >= r.depth:
            stack.pop()
        depth = r.depth - sum(f for _, f in stack)
        kids = _children(rows, i)
        fold = collapse and r.kind == "decorator" and len(kids) == 1 and kids[0].status == r.status
        stack.append((r.depth, fold))
        if fold:
            folded += f"{KIND_SYMBOL['decorator']} {r.name} › "
            continue
        answer = guard_answer(r.status) if r.guard else None
        mark = (f"[{answer}]" if answer else f"[{STATUS_SYMBOL.get(r.status, '')} {r.status}]".replace("[ ", "[")
                if r.status else "")
        line = f"{'    ' * depth}{folded}{KIND_SYMBOL.get(r.kind, '•')} {r.name}" + (
            f" {mark if answer else paint(mark, r.status, colour)}" if mark else "")
        folded = ""
        if collapse:
            idle = [c for c in kids if c.status == "NOT RUN"]
            line += f" ({len(idle)} branch{'es' if len(idle) > 1 else ''} not run)" if idle else ""
        out.append(line + (f"  {r.feedback}" if r.feedback else ""))
    return out


def _children(rows: Sequence[TreeRow], i: int) -> list[TreeRow]:
    out = []
    for r in rows[i + 1:]:
        if r.depth <= rows[i].depth:
            break
        if r.depth == rows[i].depth + 1:
            out.append(r)
    return out


def live_rows(root: Behaviour, outcome: dict[str, str] | None = None) -> list[TreeRow]:
    """Rows of a live tree; ``outcome`` (path -> word) overrides what the statuses say."""
    rows = []
    for path, node in node_paths(root):
        depth = path.count("/")
        status = (outcome or {}).get(path) or word(node.status)
        rows.append(TreeRow(depth, node_kind(node), node.name, status, node.feedback_message, not node.children,
                            is_condition(node)))
    return rows


def is_condition(node: Behaviour) -> bool:
    """A guard condition (``CheckBlackboard``): its FAILURE means "no", shown neutrally."""
    return bool(getattr(type(node), "condition", False))


class Console:
    """The compact console of ``taskctl run``: one line per status change that tells something.

    A leaf's changes (``t=2.956 Grasp RUNNING -> SUCCESS  holding the gear``) and a composite or
    decorator that fails (a recovery starts there); resets to INVALID
    are left out, but a leaf halted while running shows ``-> STOPPED``. ``verbose`` prints
    every change. It also keeps each node's outcome for the final tree (:meth:`rows`).
    """

    def __init__(self, stream: TextIO, *, colour: bool = False, verbose: bool = False) -> None:
        self.stream, self.colour, self.verbose = stream, colour, verbose
        self.outcome: dict[str, str] = {}
        self.lines = 0
        self.root: Behaviour | None = None
        self._order: dict[int, int] = {}  # id(node) -> its place in the tree's post-order

    def __call__(self, t: float, changes: Sequence[StatusChange]) -> None:
        # cause before effect: within a tick, the order the tick set the statuses in (py_trees'
        # post-order: a leaf, then the decorator and the composite its result moved; a stage
        # that finished before the next stage's nodes started)
        if self.root is None and changes:
            node = changes[0].node
            while node.parent is not None:
                node = node.parent
            self.root = node
            self._order = {id(n): i for i, n in enumerate(node.iterate())}
        for c in sorted(changes, key=lambda c: self._order.get(id(c.node), -1)):
            leaf = not c.node.children
            new = word(c.new, was_running=c.old == Status.RUNNING)
            if new != "NOT RUN":
                self.outcome[c.path] = new
            show = self.verbose or (leaf and new != "NOT RUN") or new == "FAILURE"
            if not show:
                continue
            if is_condition(c.node) and new in ("SUCCESS", "FAILURE"):  # a guard's answer, not a fault
                fb = f"  {c.node.feedback_message}" if c.node.feedback_message else ""
                self.write(f"t={t:.3f} {c.node.name} ? {'yes' if new == 'SUCCESS' else 'no'}{fb}")
                continue
            old = "" if c.old == Status.INVALID else paint(word(c.old), word(c.old), self.colour) + " "
            fb = f"  {shown(c.node.feedback_message)}" if c.node.feedback_message else ""
            self.write(f"t={t:.3f} {shown(c.node.name)} {old}-> {paint(new, new, self.colour)}{fb}")

    def event(self, t: float, kind: str, message: str) -> None:
        """A fault that fired, a recovery, a safety stop: one line, always shown."""
        self.write(f"t={t:.3f} {paint(kind.upper(), 'FAILURE' if kind == 'safety' else 'RUNNING', self.colour)} "
                   f"{message}")

    def write(self, line: str) -> None:
        print(printable(line), file=self.stream, flush=True)
        self.lines += 1

    def final_tree(self) -> None:
        """The whole tree with each node's outcome; the branches that never ran are counted, not drawn."""
        if self.root is None:
            return
        rows = live_rows(self.root, self.outcome)
        rows = [r if r.status != "NOT RUN" else TreeRow(r.depth, r.kind, r.name, r.status, "", r.leaf, r.guard)
                for r in rows]
        for line in tree_lines(rows, colour=self.colour, collapse=True):
            self.write(line)


def param_text(node: Behaviour) -> str:
    """A decorator's or composite's parameters as a task file states them (``seconds=8``,
    ``attempts=3``, ``memory=false``), for :func:`tree_lines`; ``""`` for a node built by hand."""
    info = node_info(node)
    if info is None or not dataclasses.is_dataclass(info.params):
        return ""
    bits = []
    for f in dataclasses.fields(info.params):
        v = getattr(info.params, f.name)
        bits.append(f"{f.name}={json.dumps(v) if isinstance(v, str) else str(v).lower() if isinstance(v, bool) else v}")
    if not node.children:  # a leaf's parameters are many: its type when the name hides it (`taskctl tree` lists them)
        return info.type if info.type != node.name else ""
    return info.type + (" " + ", ".join(bits) if bits else "")


def static_rows(root: Behaviour) -> list[TreeRow]:
    """Rows of a tree that has not run: no status; a decorator's or composite's feedback column
    holds its type and parameters (``retry attempts=3``: a changed timeout shows)."""
    return [TreeRow(path.count("/"), node_kind(node), node.name, "", param_text(node), not node.children)
            for path, node in node_paths(root)]


def describe_tree(root: Behaviour, *, show_status: bool = True, colour: bool = False) -> str:
    """The tree as unicode art (py_trees' ``unicode_tree``), with statuses and feedback.

    ``colour=False`` strips the terminal escape codes py_trees adds when stdout is a
    terminal, so the text is the same in a log file, a test and a console.
    """
    text = py_trees.display.unicode_tree(root, show_status=show_status)
    return text if colour else _ANSI.sub("", text)


_DOT_STYLE: dict[str, tuple[str, str]] = {  # kind -> (shape, fill), as py_trees' dot_tree
    "sequence": ("box", "orange"),
    "selector": ("octagon", "cyan"),
    "parallel": ("parallelogram", "gold"),
    "composite": ("box", "orange"),
    "decorator": ("ellipse", "ghostwhite"),
    "leaf": ("ellipse", "gray"),
}
_STATUS_PEN = {Status.SUCCESS: "green4", Status.FAILURE: "red", Status.RUNNING: "blue", Status.INVALID: "black"}


def _dot_str(s: str) -> str:
    s = "\n".join(shown(part) for part in s.split("\n"))  # a label's own line breaks stay
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


def to_dot(root: Behaviour, *, show_status: bool = False, graph_name: str = "tree") -> str:
    """The tree as Graphviz DOT text (render with ``dot -Tsvg``); no pydot needed."""
    lines = [f"digraph {_dot_str(graph_name)} {{",
             "  graph [fontname=\"helvetica\", rankdir=TB, ordering=out];",
             "  node [fontname=\"helvetica\", style=filled, fontsize=11];"]
    ids: dict[int, str] = {}

    def visit(node: Behaviour) -> None:
        nid = ids.setdefault(id(node), f"n{len(ids)}")
        kind = node_kind(node)
        shape, fill = _DOT_STYLE[kind]
        info = node_info(node)
        label = node.name
        if kind == "leaf" and info is not None and info.type != node.name:
            label += f"\n({info.type})"
        if kind == "decorator" and info is not None:
            args = ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                             for k, v in config.to_dict(info.params).items())
            label += f"\n{info.type}({args})"
        attrs = [f"label={_dot_str(label)}", f"shape={shape}", f"fillcolor={fill}"]
        if show_status:
            attrs += [f"color={_STATUS_PEN[node.status]}", "penwidth=2",
                      f"tooltip={_dot_str(node.status.value + (' -- ' + node.feedback_message if node.feedback_message else ''))}"]
        lines.append(f"  {nid} [{', '.join(attrs)}];")
        for child in node.children:
            visit(child)
            lines.append(f"  {nid} -> {ids[id(child)]};")

    visit(root)
    lines.append("}")
    return "\n".join(lines) + "\n"


_SVG_FILL = {"sequence": "#fde7c8", "selector": "#d4f1f4", "parallel": "#fbf3c2", "composite": "#fde7c8",
             "decorator": "#eceff1", "leaf": "#e8eaed"}


def tree_svg(rows: Sequence[TreeRow]) -> str:
    """The rows of :func:`tree_lines` as a self-contained SVG picture (one box per node, indented
    by depth, kind glyph, name and parameters); no Graphviz or other system package needed."""
    from xml.sax.saxutils import escape

    row_h, indent, char_w = 26, 28, 7.4
    texts = [f"{KIND_SYMBOL.get(r.kind, '•')} {r.name}" for r in rows]
    width = int(max((r.depth * indent + len(t) * 8.2 + len(r.feedback) * char_w + 40
                     for r, t in zip(rows, texts, strict=True)), default=200)) + 20
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{row_h * len(rows) + 36}" '
             'font-family="DejaVu Sans, sans-serif" font-size="13">',
             f'<text x="10" y="{row_h * len(rows) + 28}" fill="#5f6368" font-size="11">{escape(legend(False))}</text>']
    for i, (r, t) in enumerate(zip(rows, texts, strict=True)):
        x, y = 10 + r.depth * indent, 6 + i * row_h
        box_w = len(t) * 8.2 + 14
        parts.append(f'<rect x="{x}" y="{y}" width="{box_w:.0f}" height="{row_h - 6}" rx="4" '
                     f'fill="{_SVG_FILL.get(r.kind, "#e8eaed")}" stroke="#9aa0a6"/>')
        parts.append(f'<text x="{x + 7}" y="{y + 15}">{escape(t)}</text>')
        if r.depth:
            parts.append(f'<path d="M{x - indent + 8} {y - 6 + 2}V{y + 10}H{x}" fill="none" stroke="#bdc1c6"/>')
        if r.feedback:
            parts.append(f'<text x="{x + box_w + 8:.0f}" y="{y + 15}" fill="#5f6368">{escape(r.feedback)}</text>')
    parts.append("</svg>")
    return "\n".join(parts) + "\n"
