"""A tick log as plain text: the outcome, the tree with final statuses, events and stages."""

from __future__ import annotations

from taskctl.bt.display import STATUS_SYMBOL, TreeRow, legend, printable, tree_lines
from taskctl.ticklog.view.html import outcome_facts, outcome_reason
from taskctl.ticklog.view.reader import RunLog
from taskctl.ticklog.writer import stage_table


def headline(log: RunLog) -> str:
    """``Root: SUCCESS after 6.400 s simulated, 641 ticks``, or what is known of an incomplete log."""
    name, end = log.tree["name"], log.end
    if end is not None:
        return (f"{name}: {end['status']}" + (f" ({end['reason']})" if end.get("reason") else "")
                + f" after {float(end['sim_time']):.3f} s simulated, {int(end.get('ticks', 0))} ticks")
    torn = f"; the last line was cut off mid-write ({log.torn} bytes)" if log.torn else ""
    return f"{name}: incomplete log (no end line) after {log.sim_time:.3f} s simulated{torn}"


def tree_rows(log: RunLog) -> list[TreeRow]:
    rows = []
    for depth, d in log.nodes():
        hist = log.history(d["path"])
        fb = next((str(c.get("feedback")) for c in reversed(hist) if c.get("feedback")), "")
        rows.append(TreeRow(depth, d.get("kind", "leaf"), d["name"], log.final_status(d["path"]), fb,
                            not d.get("children"), d.get("guard") is True))
    return rows


def outcome_lines(log: RunLog) -> list[str]:
    """The outcome card as text: status and why, then what was achieved, forces, recoveries,
    faults and times (the figures of the page's card)."""
    status = str(log.end["status"]) if log.end is not None else "INCOMPLETE"
    why = outcome_reason(log)
    facts = outcome_facts(log)
    width = max((len(k) for k, _ in facts), default=0)
    return ([f"{STATUS_SYMBOL.get(status, '')} {status}" + (f": {why}" if why else "")]
            + [f"  {k.ljust(width)}  {v}" for k, v in facts])


def summary_text(log: RunLog) -> str:
    """The outcome card, the stage table, the tree with final statuses and the events, as plain text."""
    lines = [*outcome_lines(log)]
    if log.end is not None and log.end["stages"]:
        lines += ["", stage_table(log.end["stages"])]
    lines += ["", headline(log), *tree_lines(tree_rows(log)), legend()]
    events = [e for e in log.events if e["event"] in ("fault", "recovery", "safety")]
    if events:
        lines += ["", "events:"] + [f"  t={float(e['t']):.3f} {e['event']}: {e.get('message', '')}" for e in events]
    return printable("\n".join(lines))
