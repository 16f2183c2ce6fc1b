"""``dgaps run``: learning runs of a scenario, written to a run directory.

Core objects: ``add_arguments`` (the flags), ``scenario_from_args`` (the
scenario file with --modules, --episodes, --set and the fault flags
applied, every flag checked), ``hosts_options`` and ``launch_options`` (the
launcher's options of ``--engine zenoh``) and ``main``. The work is
``coordinator.runs.learning.learning_run``: an --out that holds a run is
refused unless --resume or --force; R runs of the in-process engine over
the cores, or over zenoh one after the other (faults from the scenario's
``[faults]`` and ``coordinator.cli.fault_flags``; ``--resume`` continues
runs whose coordinator died), each followed by what its faults and rejected
messages were.

The runs room, the launcher, numpy and matplotlib are imported inside the
functions that use them, so that ``dgaps run --help`` stays fast.
A zenoh run of more than ``ZENOH_UNASKED_EPISODES`` episodes needs an
explicit --episodes (docs/explanation/runtime.md, "How long a zenoh run takes").
"""

import argparse
import dataclasses
import sys
from pathlib import Path

from coordinator.cli import fault_flags
from coordinator.cli.flags import writable_dir
from coordinator.errors import UserError
from protocol.constants import REPLY_TIMEOUT, ROUND_TIMEOUT
from scenarios.conditions import CONDITIONS
from scenarios.loader import Faults, Scenario, load, replace, resized, with_overrides

ZENOH_UNASKED_EPISODES = 2000
"""A zenoh run of more episodes than this must say --episodes (the shipped scenarios' 100 000 take about a day)."""
ZENOH_MODULE_STEP_S = 7e-4
"""Wall seconds per module per time step of a zenoh run, for the estimate before one starts: the README's main
job measured on the 2-core machine (15 modules, central, about 210 s for 400 x 50 steps after start-up, under
load); exchanges such as agree-rc's add more."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario TOML file (or the name of a shipped one, e.g. locomotion-15)")
    p.add_argument("--engine", choices=("local", "zenoh"), default="local",
                   help="local: the fast in-process engine; zenoh: one OS process per module (default: local)")
    p.add_argument("--condition", choices=CONDITIONS, help="learning condition (default: the scenario's)")
    p.add_argument("--modules", type=int, metavar="N", help="resize the robot to N modules, keeping the width")
    p.add_argument("--episodes", type=int, metavar="N", help="episodes per run (default: the scenario's)")
    p.add_argument("--runs", type=int, default=1, metavar="R", help="independent runs, spread over the cores (default: 1)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="root seed of every random stream (default: 0)")
    p.add_argument("--out", type=Path, default=Path("runs/latest"), metavar="DIR", help="output directory (default: runs/latest)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", dest="overrides",
                   help="override one scenario value, TOML syntax; repeatable")
    p.add_argument("--tensorboard", type=Path, metavar="DIR",
                   help="also write TensorBoard event files, DIR/<condition>/run-<r> (needs the tensorboard extra)")
    p.add_argument("--workers", type=int, metavar="W", help="worker processes for --runs (default: the number of cores)")
    again = p.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true",
                       help="continue the run in --out: finished runs are kept, missing ones started; over zenoh a "
                            "run whose coordinator died continues from its last checkpoint")
    again.add_argument("--force", action="store_true",
                       help="replace the run in --out: its runs, tables, summary, plots and renders are removed first")
    v = p.add_argument_group("the Rerun viewer (the viz extra; docs/how-to/watch.md)")
    v.add_argument("--rerun", nargs="?", const="spawn", metavar="ADDRESS",
                   help="log the run to a Rerun viewer: spawn one, or send to one at ADDRESS "
                        "(rerun+http://HOST:9876/proxy); over zenoh live, episode by episode")
    v.add_argument("--rerun-save", nargs="?", const=True, metavar="FILE.rrd",
                   help="write the recording to FILE.rrd (default: DIR/run-<r>/recording.rrd, what dgaps watch opens)")
    z = p.add_argument_group("--engine zenoh")
    z.add_argument("--zenoh-config", metavar="FILE", help="zenoh JSON5 config file for every process (default: peer mode on loopback)")
    z.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="zenoh endpoint every process connects to, e.g. tcp/10.0.0.1:7447 (a router); repeatable")
    z.add_argument("--checkpoint-every", type=int, default=None, metavar="K",
                   help="modules and coordinator save their state every K episodes, so that --resume loses "
                        "nothing (default: 1; 0: only at the end, no resume)")
    z.add_argument("--record-actions", action="store_true", help="write run-<r>/actions.npy (episodes x T x N)")
    z.add_argument("--sign", action="store_true",
                   help="every process signs what it sends with a key of its own (Ed25519; the keys in "
                        "run-<r>/identity/; with --hosts, each dgaps host --sign makes its modules' keys) and takes "
                        "only what its sender signed: no module can speak for another "
                        "(docs/how-to/faults-and-resume.md)")
    z.add_argument("--reply-timeout", type=float, default=None, metavar="SECONDS",
                   help=f"a module that takes longer to answer is lost: how soon a hang is seen (default: {REPLY_TIMEOUT:g})")
    z.add_argument("--round-timeout", type=float, default=None, metavar="SECONDS",
                   help=f"an exchange round waits this long for a missing report (default: {ROUND_TIMEOUT:g})")
    z.add_argument("--check-sends", action="store_true",
                   help="every process checks each message it sends and stops on the first invalid one, naming it "
                        "(for developers: a decode per send)")
    fault_flags.add_arguments(p.add_argument_group("faults (--engine zenoh; docs/explanation/faults.md)"))
    h = p.add_argument_group("several hosts (--engine zenoh; docs/how-to/several-hosts.md)")
    h.add_argument("--hosts", type=Path, metavar="FILE",
                   help="TOML hosts file: the modules each host agent (dgaps host) runs, the coordinator host's router")
    h.add_argument("--run-id", metavar="ID", help="the run's id, as every dgaps host was given it (needed with --hosts)")
    h.add_argument("--key-file", type=Path, metavar="FILE",
                   help="the run key (dgaps key FILE; mode 600), as every host has it; default: DGAPS_RUN_KEY "
                        "(one of them needed with --hosts)")


def hosts_options(args, scenario: Scenario) -> dict:
    """The LaunchOptions fields of --hosts, --run-id and --key-file, checked; UserError naming what is wrong."""
    from coordinator.hosts.hosts_file import load_hosts
    from protocol.key_file import key_from
    from protocol.keys import check_run_id

    try:
        key = key_from(args.key_file)
        if args.run_id is not None:
            check_run_id(args.run_id)
        if args.hosts is None:
            return {"run_id": args.run_id, "run_key": key}
        hosts = load_hosts(args.hosts)
        hosts.check(scenario.robot.modules)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    for flag, given in (("--connect", args.connect), ("--zenoh-config", args.zenoh_config is not None)):
        if given:
            raise UserError(f"{flag} cannot be combined with --hosts (the hosts file's [coordinator] connect says "
                            f"where the coordinator joins)")
    if args.run_id is None:
        raise UserError("--hosts needs --run-id ID, the id every dgaps host of the run was started with")
    if key is None:
        raise UserError("--hosts needs the run key every host has: --key-file FILE or DGAPS_RUN_KEY")
    if args.runs != 1:
        raise UserError("--hosts runs one run per command (the host agents serve one run id): use --runs 1")
    return {"hosts": hosts, "run_id": args.run_id, "run_key": key}


def watch_target(args) -> "Target | None":
    """Where --rerun and --rerun-save send the recording (None: neither given); UserError without the viz extra."""
    if args.rerun is None and args.rerun_save is None:
        return None
    from coordinator.viz.recording import MissingSdk, Target, require_sdk

    try:
        require_sdk()
        if args.rerun_save is True:
            return Target(viewer=args.rerun, in_run_dir=True)
        if args.rerun_save is not None and args.runs != 1:
            raise UserError(f"--rerun-save {args.rerun_save} names one file: use --runs 1, or --rerun-save alone "
                            f"(each run's recording in its run-<r>/)")
        return Target(viewer=args.rerun, save=None if args.rerun_save is None else Path(args.rerun_save))
    except (MissingSdk, ValueError) as exc:
        raise UserError(str(exc)) from None


def _asked_for_episodes(args) -> bool:
    """The command line chose the episode budget (--episodes, or --set episode.episodes=...)."""
    return args.episodes is not None or any(o.partition("=")[0].strip() == "episode.episodes" for o in args.overrides)


def zenoh_estimate_s(scenario: Scenario) -> float:
    """Rough wall seconds of one zenoh run of the scenario, from ZENOH_MODULE_STEP_S (start-up not included)."""
    return scenario.episode.episodes * scenario.episode.steps * scenario.robot.modules * ZENOH_MODULE_STEP_S


def scenario_from_args(args) -> Scenario:
    scenario = with_overrides(load(args.scenario), args.overrides)
    if args.modules is not None:
        if args.modules < 1:
            raise UserError(f"--modules must be at least 1, got {args.modules}")
        scenario = resized(scenario, args.modules)
    if args.episodes is not None:
        if args.episodes < 1:
            raise UserError(f"--episodes must be at least 1, got {args.episodes}")
        scenario = replace(scenario, "episode", episodes=args.episodes)
    if args.runs < 1:
        raise UserError(f"--runs must be at least 1, got {args.runs}")
    zenoh_flags = [flag for flag, given in (("--zenoh-config", args.zenoh_config is not None), ("--connect", args.connect),
                                            ("--checkpoint-every", args.checkpoint_every is not None),
                                            ("--record-actions", args.record_actions), ("--sign", args.sign),
                                            ("--reply-timeout", args.reply_timeout is not None),
                                            ("--round-timeout", args.round_timeout is not None),
                                            ("--check-sends", args.check_sends),
                                            ("--hosts", args.hosts is not None), ("--run-id", args.run_id is not None),
                                            ("--key-file", args.key_file is not None)) if given]
    zenoh_flags += [flag for flag in fault_flags.given(args) if flag != "--fault"]  # a lie runs in the engine too
    if args.engine != "zenoh" and zenoh_flags:
        raise UserError(f"{zenoh_flags[0]} needs --engine zenoh")
    if args.checkpoint_every is not None and args.checkpoint_every < 0:
        raise UserError(f"--checkpoint-every must be non-negative, got {args.checkpoint_every}")
    for flag, value in (("--reply-timeout", args.reply_timeout), ("--round-timeout", args.round_timeout)):
        if value is not None and not value > 0:
            raise UserError(f"{flag} must be positive, got {value:g}")
    scenario = fault_flags.apply(scenario, args)
    if scenario.faults != Faults():
        only_lies = (all(e.kind == "lie" for e in scenario.faults.events)
                     and dataclasses.replace(scenario.faults, events=()) == Faults())
        if args.engine != "zenoh" and not only_lies:
            raise UserError("[faults] needs --engine zenoh (the local engine injects only lies); "
                            "remove the section or add --engine zenoh")
        from coordinator.faults import fault_plan

        sc = scenario
        try:
            fault_plan.plan(sc.faults, args.seed, 0, sc.robot.modules, sc.episode.episodes, sc.episode.steps)
        except ValueError as exc:
            raise UserError(str(exc)) from None
    if args.zenoh_config is not None and not Path(args.zenoh_config).is_file():
        raise UserError(f"--zenoh-config {args.zenoh_config}: no such file")
    if args.seed < 0:
        raise UserError(f"--seed must be non-negative, got {args.seed}")
    episodes = scenario.episode.episodes
    if args.engine == "zenoh" and episodes > ZENOH_UNASKED_EPISODES and not _asked_for_episodes(args):
        from coordinator.progress import duration

        raise UserError(f"{scenario.scenario.name} asks for {episodes} episodes a run; over zenoh that is roughly "
                        f"{duration(zenoh_estimate_s(scenario))} a run on a 2-core machine; say --episodes N "
                        f"(e.g. --episodes 400) or use --engine local, which computes the same run in minutes")
    return scenario


def launch_options(args, several: dict, watch: "Target | None") -> "LaunchOptions":
    """The launcher's options from the --engine zenoh flags (several: those of --hosts, checked; watch: where
    --rerun and --rerun-save send the recording)."""
    from coordinator.processes.launcher import LaunchOptions

    defaults = LaunchOptions()
    return LaunchOptions(
        zenoh_config=args.zenoh_config, connect=tuple(args.connect), record_actions=args.record_actions,
        checkpoint_every=1 if args.checkpoint_every is None else args.checkpoint_every,
        reply_timeout=args.reply_timeout or defaults.reply_timeout,
        round_timeout=args.round_timeout or defaults.round_timeout, watch=watch, check_sends=args.check_sends,
        sign=args.sign, **several)


def main(args) -> int:
    from coordinator import results
    from coordinator.analysis import tensorboard
    from coordinator.runs.learning import learning_run

    scenario = scenario_from_args(args)
    if args.tensorboard:
        tensorboard.require_writer()
    several = hosts_options(args, scenario) if args.engine == "zenoh" else {}
    watch = watch_target(args)
    options = launch_options(args, several, watch) if args.engine == "zenoh" else None
    condition = args.condition or scenario.scenario.condition
    writable_dir(args.out)
    if args.check_sends:
        from protocol.messages import check_sends

        check_sends(True)  # the launcher's own (a run over several hosts talks to the host agents)
    if args.engine == "zenoh":
        from coordinator.processes.launcher import CoordinatorKilled, LaunchError
    else:
        CoordinatorKilled = LaunchError = ()  # noqa: N806 (a local run launches nothing: no launcher error to catch)
    try:
        done = learning_run(scenario, condition, seed=args.seed, runs=args.runs, out=args.out, engine=args.engine,
                            resume=args.resume, force=args.force, workers=args.workers, options=options,
                            tensorboard=args.tensorboard, watch=watch)
    except CoordinatorKilled as exc:
        print(f"dgaps run: error: {exc} (add --resume to the same command)", file=sys.stderr)
        return 1
    except LaunchError as exc:
        print(f"dgaps run: error: {exc}", file=sys.stderr)
        return 1
    finals = ", ".join(f"{v:.2f}" for v in done.summary["final_smoothed_dx"].values())
    kept = f" ({done.kept} kept from before)" if done.kept else ""
    print(f"{scenario.scenario.name} {condition}: {len(done.runs)} run(s) x {scenario.episode.episodes} episodes{kept} "
          f"in {done.wall_s:.1f} s; final smoothed dx per run: {finals}; written to {args.out} "
          f"(learning curve: {results.CURVE_FILE})")
    return 0
