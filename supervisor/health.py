"""What a run's summary says about its own health (no I/O).

A run is ``complete`` only when the record holds every frame of every robot, no
participant failed or went missing, no robot was stopped and no message was
rejected. Whatever kept it from that is listed in ``degraded``, one reason per
entry. (Realtime timing, late frames and commands after their frame, is in the
summary's ``tracker`` figures: it does not degrade the record.) Indicators
computed over an empty record are null, never 0.0.
"""
from __future__ import annotations


def null_empty(ind: dict, have_cmd) -> dict:
    """``ind`` with P_ind / P_form / P_total set to None when the record has nothing to compute them from."""
    out = dict(ind)
    if not have_cmd.any():                     # no command of any robot: nothing to average
        out["P_ind"] = out["P_form"] = out["P_total"] = None
    elif not have_cmd.all(axis=1).any():       # no frame with every robot: no formation term
        out["P_form"] = out["P_total"] = None
    return out


def degraded(summary: dict, have_truth) -> list[str]:
    """Reasons the run is not a clean, complete run (empty when it is one); ``have_truth`` is None
    for a run without truth (real robots)."""
    out = []
    if summary.get("error"):
        out.append(f"failed: {summary['error']}")
    lost_truth = 0 if have_truth is None else int((~have_truth).sum())
    if lost_truth:
        out.append(f"{lost_truth} frame(s) of truth missing from the record")
    for robot, n in sorted((summary.get("missing_frames") or {}).items(), key=lambda x: int(x[0])):
        out.append(f"robot {robot}: {n} frame(s) without a command in the record")
    tr = summary.get("tracker") or {}
    if tr.get("watchdog_stops"):
        out.append(f"the watchdog stopped a robot {tr['watchdog_stops']} time(s) (commands ceased)")
    if summary.get("rejected_messages"):
        reasons = summary.get("rejected_by_reason") or {}
        top = ", ".join(f"{why}: {n}" for why, n in sorted(reasons.items(), key=lambda x: -x[1])[:5])
        out.append(f"rejected {summary['rejected_messages']} message(s) ({top})")
    for ev in summary.get("events") or []:
        if "lost" in ev.get("event", ""):
            out.append(ev["event"])
    return out
