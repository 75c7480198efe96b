"""The ``formation`` command line: one console script, one subcommand per role or tool.

Every subcommand reports a bad configuration as one line, ``formation: error: ...``,
with no traceback, and exits 2.
"""
from __future__ import annotations

import argparse
import json
import re
import sys
import time

from .config import ConfigError

EXIT_CONFIG = 2
EXIT_RUNTIME = 1


def _progress(prefix):
    def report(k, l):
        print(f"{prefix}: frame {k + 1}/{l} ({100.0 * (k + 1) / l:.0f}%)", file=sys.stderr, flush=True)
    return report


def print_indicators(summary, file=sys.stdout):
    print(f"{'P_ind':>10} {'P_form':>10} {'P_total':>10} {'frames':>7}", file=file)
    print(f"{summary['P_ind']:10.6f} {summary['P_form']:10.6f} {summary['P_total']:10.6f} {summary['frames']:7d}",
          file=file)
    bw = summary.get("bandwidth")
    if bw:
        print(f"error exchange: {bw['error_msgs_per_s']:.1f} msg/s, {bw['error_payload_bytes_per_s']:.0f} B/s "
              f"published, {bw['error_delivered_bytes_per_s']:.0f} B/s delivered over {bw['edges']} edges",
              file=file)
        pf = summary.get("published_fraction") or {}
        if bw.get("hold_msgs_per_s") or (pf.get("total") is not None and pf["total"] < 1.0):
            print(f"published at {100.0 * pf.get('total', 0.0):.1f}% of the frames; hold markers "
                  f"{bw.get('hold_msgs_per_s', 0.0):.1f} msg/s, {bw.get('hold_delivered_bytes_per_s', 0.0):.0f} B/s "
                  f"delivered", file=file)


def cmd_reference(args):
    from . import config, results, scenario, simulation
    t_all = time.perf_counter()
    cfg = config.load(args.config)
    sc = scenario.build(cfg)
    results.prepare_out(args.out)
    t0 = time.perf_counter()
    rec = simulation.simulate(sc, progress=_progress("reference"))
    sim_s = time.perf_counter() - t0
    summary = results.summarize(rec, sc, mode="reference", wall_time_s=sim_s,
                                frames_per_s=sc.frames / sim_s if sim_s > 0 else None,
                                total_time_s=time.perf_counter() - t_all)
    results.write_all(args.out, rec, summary, figures=not args.no_figures, mcap=args.mcap)
    print_indicators(summary)
    print(f"simulated {sc.frames} frames x {sc.m} robots in {sim_s:.3f} s; wrote {args.out}/summary.json")
    return 0


def cmd_stability(args):
    from . import config, scenario, stability, topology
    cfg = config.load(args.config)
    sc = scenario.build(cfg)
    delay = cfg["communication"]["delay_frames"] if args.delay is None else args.delay
    if delay < 0:
        raise ConfigError(f"--delay: must be >= 0, got {delay}")
    verdict = stability.analyse(sc.A, sc.gains, sc.dt, delay)
    verdict["topology"] = {"label": scenario.topology_label(cfg), "edges": topology.edges(sc.A)}
    verdict["gains"] = cfg["gains"]
    if cfg["communication"]["trigger"] == "event":
        verdict["not_covered"] = stability.EVENT_TRIGGER_NOTE
    if args.json:
        print(json.dumps(verdict))
    else:
        c, d = verdict["continuous"], verdict["discrete"]
        slow = c["slowest_mode"]
        print(f"topology {verdict['topology']['label']} ({len(verdict['topology']['edges'])} edges), "
              f"gains kp={cfg['gains']['kp']} kd={cfg['gains']['kd']} "
              f"kp_c={cfg['gains']['kp_coupling']} kd_c={cfg['gains']['kd_coupling']}")
        print(f"continuous: max real part {c['max_real']:+.6f} 1/s, slowest mode {slow[0]:+.6f} +- {slow[1]:.6f}j"
              f" -> {'stable' if c['stable'] else 'UNSTABLE'}")
        print(f"discrete:   frame period {d['frame_period']:.6f} s, neighbour errors {d['delay_frames']} frame(s) late,"
              f" spectral radius {d['spectral_radius']:.6f} -> {'stable' if d['stable'] else 'UNSTABLE'}")
        print("verdict: " + ("stable" if verdict["stable"] else "UNSTABLE"))
        if "not_covered" in verdict:
            print("note: " + verdict["not_covered"])
    return 0 if verdict["stable"] else 1


def build_parser():
    p = argparse.ArgumentParser(prog="formation", description=__doc__.splitlines()[0].replace("``", ""))
    p.add_argument("--version", action="version", version=f"formation {version()}")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("reference", help="run the exact loop in one process (the oracle)")
    r.add_argument("--config", required=True)
    r.add_argument("--out", required=True)
    r.add_argument("--no-figures", action="store_true", help="skip paths.png / errors.png")
    r.add_argument("--mcap", action="store_true", help="also write D/run.mcap (Foxglove channels)")
    r.set_defaults(func=cmd_reference)

    s = sub.add_parser("stability", help="exact stability test of the linearised loop")
    s.add_argument("--config", required=True)
    s.add_argument("--json", action="store_true")
    s.add_argument("--delay", type=int, default=None, help="neighbour errors this many frames late")
    s.set_defaults(func=cmd_stability)

    from . import roles, sweep
    roles.add_parsers(sub)
    sweep.add_sweep_parser(sub)
    return p


def version() -> str:
    """The installed distribution's version (pyproject.toml)."""
    from importlib import metadata
    try:
        return metadata.version("formation")
    except metadata.PackageNotFoundError:
        return "unknown (not installed)"


def zenoh_error_line(exc) -> str:
    """A Zenoh error as one line, without the Rust source locations it carries."""
    text = re.sub(r" at /\S+?\.rs:\d+\.?", "", str(exc))
    return " ".join(text.split())


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    from . import roles
    try:
        roles.check_endpoints(args)
        return args.func(args)
    except ConfigError as exc:
        print(f"formation: error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except Exception as exc:
        if type(exc).__name__ != "ZError":       # zenoh.ZError, without importing zenoh here
            raise
        print(f"formation: error: zenoh: {zenoh_error_line(exc)}", file=sys.stderr)
        return EXIT_RUNTIME
    except KeyboardInterrupt:
        print("formation: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
