"""Who stalled a lockstep frame: the robots that went silent, apart from those only waiting on them.

In lockstep an agent publishes its error as soon as it has its pose, then waits for the
errors of the robots it receives from. When the tracker misses commands of frame k past the
timeout, it asks every agent (``stall`` on ``run``) which neighbours' errors it still waits
for; the agents answer on their ``stats`` key (``waiting``, with ``on`` = those robots). A
robot that misses its command and does not answer has gone silent itself (stopped, frozen,
cut off); one that answers is blocked only by the robots it names.
"""
from __future__ import annotations


def _ids(robots):
    robots = sorted(robots)
    return f"robot {robots[0]}" if len(robots) == 1 else "robots " + ", ".join(map(str, robots))


def stall_message(k, timeout, missing, waiting) -> str:
    """One line for a lockstep stall at frame ``k``.

    ``missing``: robots (1-based) without a command for frame k; ``waiting``: ``{robot: [robots
    whose error it still waits for]}`` from the robots that answered the stall query.
    """
    silent = [i for i in missing if i not in waiting]
    parts = [f"lockstep timeout: no command for frame {k} within {timeout:g} s from robot(s) {sorted(missing)}"]
    if silent:
        parts.append(f"{_ids(silent)} went silent (no command, no answer)")
    by_source = {}
    for i in sorted(i for i in missing if i in waiting):
        by_source.setdefault(tuple(sorted(waiting[i])), []).append(i)
    for on, who in by_source.items():
        if on:
            parts.append(f"{_ids(who)} only {'waits' if len(who) == 1 else 'wait'} for the error of {_ids(on)}")
        else:
            parts.append(f"{_ids(who)} answered but {'waits' if len(who) == 1 else 'wait'} for no error "
                         f"(its command was lost)")
    return "; ".join(parts)
