"""The ``formation`` command line: one console script, one subcommand per role or tool.

Every subcommand reports a bad configuration as one line, ``formation: error: ...``,
with no traceback, and exits 2.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import sys

from .config import ConfigError

EXIT_CONFIG = 2
EXIT_RUNTIME = 1


def _progress(prefix):
    def report(k, l):
        print(f"{prefix}: frame {k + 1}/{l} ({100.0 * (k + 1) / l:.0f}%)", file=sys.stderr, flush=True)
    return report


def cmd_reference(args):
    from . import config, reference, report, results
    cfg = config.load(args.config)
    results.prepare_out(args.out)
    summary, rec = reference.run(cfg, progress=_progress("reference"), out_dir=args.out)
    results.write_all(args.out, rec, summary, figures=not args.no_figures, mcap=args.mcap, npz=False)
    report.print_indicators(summary)
    print(f"simulated {summary['frames']} frames x {summary['robots']} robots in {summary['wall_time_s']:.3f} s; "
          f"wrote {args.out}/summary.json")
    return 0


def cmd_sweep(args):
    """``formation sweep``: every run of a sweep file, on the distributed system or in this process."""
    from . import launch, reference, report, sweep, sweep_rows
    _base, specs = sweep.load_sweep(args.config)
    print(f"sweep {args.config}: {len(specs)} run(s), runner {args.runner}, output {args.out}",
          file=sys.stderr, flush=True)
    if args.runner == "distributed":
        # router, tracker and agents start once; the supervisor runs every spec and writes the outputs
        return launch.run_system(args.config, args.out, mcap=args.mcap, secure=args.secure)
    bar = report.ProgressBar(len(specs))
    try:
        summaries = reference.run_sweep(specs, args.out, bar, figures=not args.no_run_figures, mcap=args.mcap)
    finally:
        bar.close()
    rows = [sweep_rows.row(s, summ) for s, summ in zip(specs, summaries)]
    sweep_rows.write_outputs(args.out, rows, sweep.run_dirs(args.out, specs), figures=not args.no_figures)
    print(report.format_table(rows))
    print(f"wrote {os.path.join(args.out, 'sweep.json')}, sweep.csv and figures", file=sys.stderr)
    return 1 if any(r.get("error") for r in rows) else 0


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

    from . import roles
    roles.add_parsers(sub)

    sw = sub.add_parser("sweep", help="run every combination of a sweep file (topologies x cases x communication)")
    sw.add_argument("--config", required=True, help="sweep file: a run configuration plus a [sweep] table")
    sw.add_argument("--out", required=True, help="output folder D (D/runs/<name>/, D/sweep.json, D/sweep.csv, figures)")
    sw.add_argument("--runner", choices=("distributed", "reference"), default="distributed",
                   help="distributed: the Zenoh system (formation.launch); reference: in-process oracle")
    sw.add_argument("--no-figures", action="store_true", help="skip the sweep figures")
    sw.add_argument("--secure", action="store_true",
                    help="distributed runner: throwaway keys, every role over mutual TLS with access control")
    sw.add_argument("--no-run-figures", action="store_true",
                   help="skip each run's paths.png / errors.png (reference runner)")
    sw.add_argument("--mcap", action="store_true", help="also write D/runs/<name>/run.mcap for every run")
    sw.set_defaults(func=cmd_sweep)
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
