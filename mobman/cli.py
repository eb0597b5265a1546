"""The ``mobman`` command line: robots, run, node, plot, bench, sweep."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from mobman.boundary import boundary, exit_code
from mobman.errors import MobmanError


def _cmd_robots(args: argparse.Namespace) -> int:
    from mobman.robots.catalog import BUNDLED, load_robot

    action = getattr(args, "robots_command", None)
    if action == "show":
        from mobman.robots.describe import describe, describe_text

        info = describe(load_robot(args.name))
        print(json.dumps(info, indent=2) if args.json else describe_text(info))
        return 0
    if action == "export":
        from mobman.robots.export import export_urdf

        out = export_urdf(args.name, args.file)
        for w in out.warnings:
            print(f"mobman: warning: {w}", file=sys.stderr)
        meshes = (f"{len(out.meshes)} STL meshes in {out.meshes[0].parent}" if out.meshes
                  else "no mesh file: primitive shapes only")
        print(f"wrote {out.path} ({len(out.joints)} joints, end-effector link "
              f"{out.end_effector!r}, {meshes})")
        return 0
    rows = []
    for name in BUNDLED:
        r = load_robot(name)
        rows.append((name, r.nq, r.nv, r.platform.kind, r.ee_frame))
    if args.json:
        print(json.dumps([dict(zip(("name", "nq", "nv", "platform", "end_effector"), row,
                                   strict=True)) for row in rows], indent=2))
        return 0
    print(f"{'robot':<16}{'nq':>4}{'nv':>4}  {'platform':<10}end-effector")
    for name, nq, nv, kind, ee in rows:
        print(f"{name:<16}{nq:>4}{nv:>4}  {kind:<10}{ee}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from mobman.experiments.runner import run_scenario
    from mobman.experiments.scenario import load_scenario

    overrides = list(args.set or ())
    if getattr(args, "allow_infeasible", False):  # after the file's and --set's own value
        overrides.append('task.infeasible="warn"')
    sc = load_scenario(args.scenario, overrides)
    live_options = {"speed": args.speed, "open_browser": args.open, "host": args.host,
                    "allow_remote": args.allow_remote}
    summary = run_scenario(
        sc, args.out, live=args.viz, replay=not args.no_replay, plots=not args.no_plots,
        progress=not args.quiet, live_options=live_options, force=args.force,
        overrides=overrides, command=getattr(args, "command_line", None),
    )
    fe = summary["formation_error"]["max_after_transient"]
    print(f"{summary['scenario']}: {summary['n_robots']} robots, "
          f"{summary['sim_time_s']:.1f} s simulated in {summary['wall_time_s']:.1f} s "
          f"(real-time factor {summary['real_time_factor'] or 0:.1f})")
    if summary.get("jit_compile_s", 0.0) > 0.5:
        print(f"  of which {summary['jit_compile_s']:.1f} s compiling mobman's kernels "
              "(once: later runs load them from the cache)")
    if fe:
        print("max |error| after the transient: " +
              ", ".join(f"{k}={v:.4f}" for k, v in fe.items()))
    else:
        print(f"no sample after the transient ({summary['transient_s']} s): "
              f"{summary['stop_reason'] or 'the run is shorter'}")
    collided = _report_safety(summary.get("safety") or {})
    done = _report_task(summary.get("task") or {})
    print(f"results in {args.out}")
    if (summary.get("network") or {}).get("lost_nodes"):
        return 3  # a node was lost: the team was stopped, the run ended early
    if (summary.get("envelope") or {}).get("status") == "stopped":
        return 5  # the run ended with the envelope supervisor's controlled stop
    if not summary["completed"]:
        return 3
    if collided and not args.allow_collisions:
        return 4
    if not done and not args.allow_incomplete:
        return 6
    return 0


def _report_task(task: dict) -> bool:
    """Print how far the run got with its task; True if it did its task."""
    if not task:
        return True
    worst = task["max_error_after_transient"]
    err = ", ".join(f"{v:.3f} {unit}" for v, unit in ((worst["position_m"], "m"),
                                                      (worst["angle_rad"], "rad"))
                    if v is not None) or "none"
    tol = task["tolerance"]
    line = (f"{100 * task['trajectory_fraction']:.1f} % of the trajectory "
            f"({task['trajectory_time_s']:.1f} s), largest error after the transient {err} "
            f"(tolerance {tol['position_m']} m, {tol['angle_rad']} rad)")
    print(f"task {'done' if task['completed'] else 'incomplete'}: {line}")
    if not task["completed"]:
        print(f"TASK INCOMPLETE: {task['reason']} (summary.json task)")
    return bool(task["completed"])


def _report_safety(safety: dict) -> bool:
    """Print the run's collisions and limit violations plainly; True if it collided."""
    collisions = safety.get("collisions") or []
    if collisions:
        print(f"COLLISION: {len(collisions)} contact interval(s), e.g. " + "; ".join(
            f"{' / '.join(map(str, c['between']))} from t = {c['t_start']:.2f} to "
            f"{c['t_end']:.2f} s ({1000 * c['max_penetration_m']:.0f} mm deep)"
            for c in collisions[:3]) + " (summary.json safety.collisions)")
        if "filter" in safety and safety["filter"] is None:
            print("  the safety filter was off (safety.filter = false): nothing kept the "
                  "footprints apart whatever the layers above asked")
    for key, what in (("v_ref_envelope_ratio_max", "commanded"), ("velocity_limit_ratio_max",
                                                                  "measured")):
        over = {k: v for k, v in (safety.get(key) or {}).items() if v is not None and v > 1.0}
        if over:
            print(f"velocity limits exceeded ({what}): " + ", ".join(
                f"{k} {v:.2f}x" for k, v in over.items()))
    own = safety.get("self_contacts") or []
    if own:
        print(f"self-contacts (not collisions): {len(own)} interval(s), e.g. " + "; ".join(
            f"{c['robot']} {' / '.join(c['bodies'])} from t = {c['t_start']:.2f} to "
            f"{c['t_end']:.2f} s" for c in own[:3]) + " (summary.json safety.self_contacts)")
    below = safety.get("ee_below_floor_s") or 0.0
    if below > 0:
        print(f"end-effectors below the floor for {below:.2f} s")
    return bool(collisions)


def _cmd_node(args: argparse.Namespace) -> int:
    from mobman.experiments.scenario import load_scenario

    if args.role == "plant":
        if not args.out:
            print("mobman: error: mobman node plant needs --out (the run folder)",
                  file=sys.stderr)
            return 2
        args.set = [*(args.set or ()), "deployment.mode=zenoh", "deployment.launch=false"]
        if args.listen:
            args.set.append(f"deployment.listen={args.listen}")
        for name, value in (("viz", False), ("no_replay", False), ("no_plots", False),
                            ("speed", 1.0), ("open", False), ("host", "127.0.0.1"),
                            ("allow_remote", False), ("quiet", False), ("force", False),
                            ("allow_collisions", False), ("allow_incomplete", False),
                            ("allow_infeasible", False)):
            setattr(args, name, getattr(args, name, value))
        return _cmd_run(args)
    from mobman.deployment.launcher import run_node

    sc = load_scenario(args.scenario, args.set or ())
    return run_node(args.role, sc, args.robot, [args.listen] if args.listen else [],
                    [args.connect] if args.connect else [])


def _cmd_plot(args: argparse.Namespace) -> int:
    from mobman.experiments.run_folder import add_to_manifest
    from mobman.viz.figures import plot_run

    out = args.dir if args.out is None else args.out
    for p in plot_run(args.dir, args.out, note=lambda name: add_to_manifest(out, [name])):
        print(p)
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from mobman.experiments.bench import bench_command

    return bench_command(args)


def _cmd_sweep(args: argparse.Namespace) -> int:
    from mobman.experiments.sweep import sweep_command

    return sweep_command(args)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``mobman``."""
    p = argparse.ArgumentParser(prog="mobman", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("robots", help="list the bundled robots, show one, export one as URDF")
    s.add_argument("--json", action="store_true", help="print JSON")
    s.set_defaults(func=_cmd_robots)
    rsub = s.add_subparsers(dest="robots_command")
    r = rsub.add_parser("show", help="what a bundled robot is made of")
    r.add_argument("name")
    r.add_argument("--json", action="store_true", help="print JSON")
    r = rsub.add_parser("export", help="write a bundled robot as one URDF (STL meshes beside it)")
    r.add_argument("name")
    r.add_argument("file", help="the .urdf file to write")

    s = sub.add_parser("run", help="run a scenario file")
    s.add_argument("scenario")
    s.add_argument("--out", required=True, help="output directory")
    s.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a scenario value, e.g. dynamics.mode=fixed (repeatable)")
    viz = s.add_mutually_exclusive_group()
    viz.add_argument("--viz", action="store_true", help="stream to a live meshcat viewer")
    viz.add_argument("--no-viz", action="store_true", help="no live viewer (the default)")
    s.add_argument("--no-replay", action="store_true", help="do not write replay.html")
    s.add_argument("--no-plots", action="store_true", help="do not write the PNG plots")
    s.add_argument("--speed", type=float, default=1.0, help="live pacing: x real time")
    s.add_argument("--open", action="store_true", help="open the live viewer in a browser")
    s.add_argument("--host", default="127.0.0.1", help="live viewer address (loopback)")
    s.add_argument("--allow-remote", action="store_true",
                   help="let the live viewer listen beyond loopback (warns)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.add_argument("--force", action="store_true",
                   help="write into a non-empty --out folder that is not a mobman run")
    s.add_argument("--allow-collisions", action="store_true",
                   help="exit with 0 even when the run had a collision (default: exit code 4)")
    s.add_argument("--allow-incomplete", action="store_true",
                   help="exit with 0 even when the run did not do its task: trajectory "
                        "unfinished or error beyond [task] tolerance (default: exit code 6)")
    s.add_argument("--allow-infeasible", action="store_true",
                   help="run a task the checks before the run find beyond what the robots "
                        "can do (speeds, turns, the arms' pull), with a warning (default: "
                        "refused, exit code 2; task.infeasible)")
    s.set_defaults(func=_cmd_run)

    s = sub.add_parser("node", help="run one node of a deployed team (docs/deployment.md)")
    s.add_argument("role", choices=("formation", "robot", "plant"))
    s.add_argument("scenario")
    s.add_argument("--robot", type=int, default=None, metavar="I",
                   help="robot node: its index (robots I*k .. I*k+k-1, k = "
                        "deployment.robots_per_process)")
    s.add_argument("--connect", default=None, metavar="ENDPOINT",
                   help="a Zenoh endpoint to connect to, e.g. tcp/192.168.1.10:7447")
    s.add_argument("--listen", default=None, metavar="ENDPOINT",
                   help="a Zenoh endpoint to listen on (plant default: tcp/127.0.0.1:7447)")
    s.add_argument("--out", default=None, help="plant node: the run folder")
    s.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a scenario value (the same on every node; repeatable)")
    s.add_argument("--quiet", action="store_true", help="plant node: no progress bar")
    s.add_argument("--force", action="store_true")
    s.add_argument("--allow-incomplete", action="store_true",
                   help="plant node: exit with 0 even when the task was not done")
    s.set_defaults(func=_cmd_node)

    s = sub.add_parser("plot", help="regenerate the plots of a run directory")
    s.add_argument("dir")
    s.add_argument("--out", default=None)
    s.set_defaults(func=_cmd_plot)

    from mobman.experiments.bench import add_bench_arguments
    from mobman.experiments.sweep import add_sweep_arguments

    s = sub.add_parser("bench", help="benchmark the control step and the loop")
    add_bench_arguments(s)
    s.set_defaults(func=_cmd_bench)

    s = sub.add_parser("sweep", help="run a campaign of scenarios")
    add_sweep_arguments(s)
    s.set_defaults(func=_cmd_sweep)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``mobman`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    args.command_line = ["mobman", *argv]
    try:
        with boundary(f"mobman {args.command}"):
            return int(args.func(args) or 0)
    except MobmanError as exc:
        print(f"mobman: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return exit_code(exc)
    except KeyboardInterrupt:
        print("mobman: interrupted", file=sys.stderr)
        return 130
